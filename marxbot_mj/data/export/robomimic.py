"""robomimic's HDF5 dataset layout, written with h5py.

    FILE.hdf5
      data                 attrs: total (frames), env_args (JSON: env_name, type, env_kwargs),
                           marxbot (JSON: what it was exported from)
        demo_<run>         attrs: num_samples, and the run's seed, split, reached, ...
          obs/scan_distance (N, 180) float32, obs/scan_colour (N, 180, 3) uint8,
          obs/goal (N, 4) float32
          next_obs/...     the same keys one step later (the last row repeats the last obs);
                           left out with next_obs False
          actions (N, 2) float32, rewards (N,) float32, dones (N,) int64
          states (N, 3) float64: the privileged pose (x, y, yaw) before each action
      mask/train, mask/valid, mask/test   demo names (bytes) of our splits, where non-empty

Demos are named by the dataset's run index, so `demo_17` is run 17 whatever is exported.
Sources followed: docs/EXPORT.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from marxbot_mj.data.export.config import ExportConfig
from marxbot_mj.data.export.source import Episodes, provenance

# robomimic's EnvType (robomimic/envs/env_base.py): 1 robosuite, 2 gym, 3 iGibson MOMART. Ours
# is a dm_env task; GYM_TYPE is the one for environments made by name from keyword arguments.
GYM_TYPE = 2
MASKS = {"train": "train", "validation": "valid", "test": "test"}  # robomimic's filter keys
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def env_args(episodes: Episodes) -> dict:
    """What makes the environment again: `marxbot_mj.load(env_name, **env_kwargs)`."""
    config = episodes.config
    kwargs = {k: config[k] for k in ("station", "max_steps", "steps_after_goal", "wheel_noise",
                                     "scan_noise", "expert")}  # fmt: skip
    return {"env_name": config["task"], "type": GYM_TYPE, "env_kwargs": kwargs}


def _next(values: np.ndarray) -> np.ndarray:
    """The observation after each step: the next row, the last row repeated (not recorded)."""
    return np.concatenate([values[1:], values[-1:]])


def write(episodes: Episodes, path: Path, config: ExportConfig) -> None:
    options = {} if config.compression == "none" else {"compression": config.compression}
    if config.compression == "gzip":
        options.update(compression_opts=4, shuffle=True)
    obs = {
        "scan_distance": episodes.scan_distance,
        "scan_colour": episodes.scan_colour,
        "goal": episodes.goal,
    }
    meta = episodes.run_meta
    splits = episodes.split_names()
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = episodes.frames
        data.attrs["env_args"] = json.dumps(env_args(episodes))
        data.attrs["marxbot"] = json.dumps(provenance(episodes))
        for e, (start, n, run) in enumerate(
            zip(episodes.starts, episodes.lengths, episodes.runs, strict=True)
        ):
            rows = slice(int(start), int(start + n))
            demo = data.create_group(f"demo_{run}")
            demo.attrs["num_samples"] = int(n)
            demo.attrs["split"] = splits[e]
            for key in ("seed", "reached", "steps_to_goal", "initial_pose", "goal_pose"):
                demo.attrs[key] = meta[key][e]
            demo.attrs["final_pose"] = meta["final_pose"][e]
            for key, values in obs.items():
                demo.create_dataset(f"obs/{key}", data=values[rows], **options)
                if config.next_obs:
                    demo.create_dataset(f"next_obs/{key}", data=_next(values[rows]), **options)
            demo.create_dataset("actions", data=episodes.action[rows], **options)
            demo.create_dataset("rewards", data=episodes.reward[rows], **options)
            demo.create_dataset("dones", data=episodes.done[rows].astype(np.int64), **options)
            demo.create_dataset("states", data=episodes.robot_pose[rows], **options)
        for split, key in MASKS.items():
            names = [
                f"demo_{run}" for run, s in zip(episodes.runs, splits, strict=True) if s == split
            ]
            if names:
                f.create_dataset(f"mask/{key}", data=np.array(names, dtype="S"))


OUTPUT = None  # one file: recognised by `is_export`, not by a manifest


def is_export(path: Path) -> bool:
    """An HDF5 file this writer wrote (its `data` group carries our provenance), which
    --overwrite may replace; any other file is refused."""
    try:
        with open(path, "rb") as f:
            if f.read(8) != HDF5_SIGNATURE:
                return False
        with h5py.File(path, "r") as f:
            return "marxbot" in f["data"].attrs
    except (OSError, KeyError, TypeError):
        return False
