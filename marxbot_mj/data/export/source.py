"""The steps both exports write, read once from a dataset, with what they derive from it.

Per step t of a run (docs/EXPORT.md says the same for users):

* observations: the scan (distance, colour) and the goal as the network sees it,
  `episode.goal_observation(goal_pose)` = (x, y, cos yaw, sin yaw);
* action: `expert_command_clamped` (default) or `applied_command`;
* reward: `episode.reward` of the position and heading errors *after* the step, i.e. of the
  next step's pose, or of the run's `final_pose` for its last step;
* done: true at the run's last step only;
* the goal pose (x, y, yaw) and the command applied at each step, from which LeRobot's
  `observation.state` is made (the goal and the previous step's applied command).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from marxbot_mj.data.dataset import SPLITS, Dataset
from marxbot_mj.data.export.config import ACTIONS, ExportError
from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import goal_observation, reward
from marxbot_mj.resources import free_memory
from marxbot_mj.world import stations
from marxbot_mj.world.geometry import pose_errors

# Bytes a step takes in memory while exported: the arrays read (~1.4 kB) and the columns and
# statistics made from them (LeRobot's observation.environment_state alone 2.9 kB); measured
# peak 7.1 kB a step (1.3 GB) on a 2000-run Task 1 dataset, and half as much again for margin.
MEMORY_PER_STEP = 10752


@dataclass(frozen=True)
class Episodes:
    """The exported runs (episodes), back to back along the step axis, in run order."""

    source: Path
    config: dict[str, Any]
    identity: str
    action_key: str  # the dataset key the action column was read from
    split: str  # "all" or the one split exported
    task: str  # the task in words (LeRobot's task string)
    runs: np.ndarray  # (E,) int64 source run index of each episode
    lengths: np.ndarray  # (E,) int64 steps per episode
    run_meta: dict[str, np.ndarray]  # the dataset's per-run arrays (meta/), rows of these runs
    scan_distance: np.ndarray  # (T, 180) float32
    scan_colour: np.ndarray  # (T, 180, 3) uint8
    goal: np.ndarray  # (T, 4) float32
    robot_pose: np.ndarray  # (T, 3) float64, privileged
    action: np.ndarray  # (T, 2) float32
    reward: np.ndarray  # (T,) float32
    done: np.ndarray  # (T,) bool
    goal_pose: np.ndarray  # (T, 3) float64, x, y, yaw as stored
    applied_command: np.ndarray  # (T, 2) float32, the command sent to the motors at the step

    @property
    def count(self) -> int:
        return len(self.runs)

    @property
    def frames(self) -> int:
        return len(self.action)

    @property
    def starts(self) -> np.ndarray:
        """(E,) first row of each episode."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    @property
    def frame_index(self) -> np.ndarray:
        """(T,) int64 step of each row within its episode."""
        return np.arange(self.frames, dtype=np.int64) - np.repeat(self.starts, self.lengths)

    @property
    def episode_index(self) -> np.ndarray:
        """(T,) int64 episode (0 .. E-1) of each row."""
        return np.repeat(np.arange(self.count, dtype=np.int64), self.lengths)

    def split_names(self) -> list[str]:
        return [SPLITS[code] for code in self.run_meta["split"]]


def check_memory(steps: int) -> None:
    """Refuse, before reading, a dataset too large to export in this machine's free memory."""
    need = steps * MEMORY_PER_STEP
    free = free_memory()
    if need > free:
        raise ExportError(
            f"exporting {steps:,} steps needs about {need / 2**30:.1f} GiB of memory and "
            f"{free / 2**30:.1f} GiB are free: export one split at a time (--split) or free memory"
        )


def read_source(path: str | Path, *, action: str = "expert", split: str = "all") -> Episodes:
    """The runs of dataset folder `path` (those of `split`, or all) with the derived columns."""
    ds = Dataset.open(path)  # DatasetError (a ValueError) names what is wrong with the folder
    if not ds.complete:
        raise ExportError(
            f"{path} is an unfinished dataset ({ds.num_runs} of {ds.config['runs']} runs): "
            "run the same `marxbot-mj generate` command again to finish it, then export"
        )
    codes = ds.runs["split"]
    chosen = (
        np.arange(ds.num_runs) if split == "all" else np.flatnonzero(codes == SPLITS.index(split))
    )
    if not len(chosen):
        raise ExportError(f"{path} has no {split} runs to export")
    lengths = np.diff(np.concatenate([[0], ds.episode_ends]))[chosen].astype(np.int64)
    check_memory(int(lengths.sum()))
    key = ACTIONS[action]
    keys = ["scan_distance", "scan_colour", "goal_pose", "robot_pose", key]
    keys += [] if key == "applied_command" else ["applied_command"]
    steps = ds.steps(split=None if split == "all" else split, keys=keys)
    run_meta = {name: values[chosen] for name, values in ds.runs.items()}
    # The pose after each step: the next row's, or the run's final pose after its last step.
    ends = np.cumsum(lengths) - 1
    after = np.empty_like(steps["robot_pose"])
    after[:-1] = steps["robot_pose"][1:]
    after[ends] = run_meta["final_pose"]
    position, heading = pose_errors(after, steps["goal_pose"])
    done = np.zeros(len(after), dtype=bool)
    done[ends] = True
    config = ds.config
    station = stations.get(config["station"]).description
    task = f"{tasks.get(config['task']).description} ({station} station)"
    return Episodes(
        source=Path(path),
        config=config,
        identity=ds.identity,
        action_key=key,
        split=split,
        task=task,
        runs=chosen.astype(np.int64),
        lengths=lengths,
        run_meta=run_meta,
        scan_distance=steps["scan_distance"],
        scan_colour=steps["scan_colour"],
        goal=goal_observation(steps["goal_pose"]),
        robot_pose=steps["robot_pose"],
        action=steps[key],
        reward=reward(position, heading).astype(np.float32),
        done=done,
        goal_pose=steps["goal_pose"],
        applied_command=steps["applied_command"],
    )


def provenance(episodes: Episodes) -> dict[str, Any]:
    """What an export was made from, stored beside it (LeRobot: meta/marxbot.json; robomimic:
    the `marxbot` attribute of `data`)."""
    from importlib import metadata

    return {
        "source": str(episodes.source.absolute()),
        "identity": episodes.identity,
        "config": episodes.config,
        "action": episodes.action_key,
        "split": episodes.split,
        "reward": "marxbot_mj.episode.rules.reward of the pose errors after the step",
        "exported_by": f"marxbot-mj {metadata.version('marxbot-mj')}",
    }
