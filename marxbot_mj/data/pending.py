"""Finished runs a dataset could not commit yet, kept on disk across an interruption.

Runs are committed in run order, so when a run is interrupted the runs that finished after a
slower earlier one cannot be committed. They are saved here instead (one `.npz` a run, written
atomically) and the next `generate` of the same dataset takes them back rather than simulating
them again; once the dataset is complete the folder is removed. Each file names the dataset's
config digest, so runs of another config are never taken.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

FOLDER = "pending"
_RESULT = ("length", "steps_to_goal", "reached", "final_pose")


def config_digest(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def save(folder: Path, runs: dict[int, tuple[dict, dict]], digest: str) -> int:
    """Write each run (index -> (steps, result)) to `folder`; returns how many were saved."""
    folder.mkdir(parents=True, exist_ok=True)
    for run, (steps, result) in runs.items():
        path = folder / f"run_{run:09d}.npz"
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as file:
            np.savez(
                file,
                digest=np.array(digest),
                **{f"step/{k}": v for k, v in steps.items()},
                **{f"result/{k}": np.asarray(result[k]) for k in _RESULT},
            )
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    return len(runs)


def load(folder: Path, first: int, digest: str) -> dict[int, tuple[dict, dict]]:
    """The saved runs with index >= `first` whose config digest is `digest`."""
    out: dict[int, tuple[dict, dict]] = {}
    for path in sorted(folder.glob("run_*.npz")) if folder.is_dir() else ():
        run = int(path.stem.split("_")[1])
        if run < first:
            continue
        with np.load(path) as saved:
            if str(saved["digest"]) != digest:
                continue
            steps = {k[5:]: saved[k] for k in saved.files if k.startswith("step/")}
            result = {k: saved[f"result/{k}"] for k in _RESULT}
        result = {
            "length": int(result["length"]),
            "steps_to_goal": int(result["steps_to_goal"]),
            "reached": bool(result["reached"]),
            "final_pose": result["final_pose"],
        }
        out[run] = (steps, result)
    return out


def clear(folder: Path) -> None:
    if folder.is_dir():
        shutil.rmtree(folder)
