"""Run datasets: zarr v3 groups with episodes concatenated along the step axis.

Layout (documented for other tools in docs/DATASET.md)::

    DIR/dataset.zarr/
      zarr.json                  attrs: format, version, config, versions, model_hash, complete
      data/<step key>            (total_steps, ...) one row per control step, runs back to back
      meta/<run key>             (runs, ...) one row per run
      meta/episode_ends          (runs,) int64, exclusive end of each run in data/
      commit/zarr.json           the commit record: committed runs and steps, block checksums

A block of runs is committed by writing all its rows, then atomically replacing the commit
record (`marxbot_mj.data.commit`): readers and resumes trust the record, so rows beyond it
belong to a block that was interrupted, and a resume cuts them off. Opening a dataset checks
its layout against the record; `Dataset.verify` and `check_dataset` also check every block's
checksum (`marxbot_mj.data.check`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from marxbot_mj.data.check import (
    CheckReport,
    Layout,
    check_store,
    committed_record,
    content_problems,
    layout_problems,
    open_group,
    read_rows,
)
from marxbot_mj.data.commit import (
    CommitRecord,
    DatasetDamaged,
    DatasetError,
    Problem,
)
from marxbot_mj.data.output import LOCK_NAME, MANIFEST_NAME

__all__ = [
    "FORMAT",
    "OWN_FILES",
    "RUN_KEYS",
    "SPLITS",
    "STEP_KEYS",
    "VERSION",
    "CheckReport",
    "Dataset",
    "DatasetDamaged",
    "DatasetError",
    "Problem",
    "check_dataset",
    "split_assignment",
]

FORMAT = "marxbot-mj-dataset"
VERSION = 3  # 3: commit record with block checksums; 2: scan_colour uint8 (was float32)
STORE_NAME = "dataset.zarr"
# Everything marxbot-mj writes into a dataset folder (generate, plot_dataset, record_dataset).
ENTRIES = (STORE_NAME, "summary.json", "figures", "recordings", "pending")
OWN_FILES = (*ENTRIES, MANIFEST_NAME, LOCK_NAME)
SPLITS = ("train", "validation", "test")  # split codes 0, 1, 2 in meta/split

# name: (shape after the step axis, dtype, meaning)
STEP_KEYS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "scan_distance": ((180,), "float32", "m, ray i at angle -pi + i*2pi/180 in the robot frame"),
    "scan_colour": ((180, 3), "uint8", "8-bit RGB of the surface each ray hit"),
    "robot_pose": ((3,), "float64", "x, y (m), yaw (rad) in the station frame"),
    "goal_pose": ((3,), "float64", "x, y (m), yaw (rad) in the station frame"),
    "expert_command": ((2,), "float32", "left, right rim speed (m/s) as the law computed it"),
    "expert_command_clamped": ((2,), "float32", "the same, clamped to +-0.30 m/s"),
    "applied_command": ((2,), "float32", "left, right rim speed (m/s) sent to the motors"),
    "position_error": ((), "float32", "m from the goal position"),
    "heading_error": ((), "float32", "rad, |wrapped yaw - goal yaw|"),
    "goal_reached": ((), "bool", "within 1 mm and 0.5 deg of the goal at this step"),
    "station_contact": ((), "bool", "the robot touches the station at this step"),
}
RUN_KEYS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "seed": ((), "uint64", "first word of SeedSequence(seed).spawn(runs)[i].generate_state"),
    "initial_pose": ((3,), "float64", "x, y, yaw at reset"),
    "final_pose": ((3,), "float64", "x, y, yaw after the run's last command"),
    "goal_pose": ((3,), "float64", "x, y, yaw of the goal"),
    "reached": ((), "bool", "the goal was reached within the step limit"),
    "steps_to_goal": ((), "int32", "control steps until first reached, -1 if never"),
    "split": ((), "uint8", "0 train, 1 validation, 2 test"),
}
EPISODE_ENDS = "meta/episode_ends"
# Every array by its path, (trailing shape, dtype), in the order a block writes them: the step
# rows, the run rows, the episode ends.
ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    **{f"data/{k}": (shape, dtype) for k, (shape, dtype, _) in STEP_KEYS.items()},
    **{f"meta/{k}": (shape, dtype) for k, (shape, dtype, _) in RUN_KEYS.items()},
    EPISODE_ENDS: ((), "int64"),
}
LAYOUT = Layout(FORMAT, VERSION, ARRAYS, EPISODE_ENDS)


SPLIT_FRACTIONS = (0.7, 0.15, 0.15)  # runs for training, validation, test


def split_assignment(n_runs: int, seed: int, fractions: Sequence[float] = SPLIT_FRACTIONS):
    """Split code per run: exact counts (train, validation, test) from a seeded permutation."""
    counts = [int(round(f * n_runs)) for f in fractions[:-1]]
    codes = np.full(n_runs, len(fractions) - 1, dtype=np.uint8)
    order = np.random.default_rng(np.random.SeedSequence([seed, 0x5B17])).permutation(n_runs)
    start = 0
    for code, count in enumerate(counts):
        codes[order[start : start + count]] = code
        start += count
    return codes


def _store_path(path: str | Path) -> Path:
    path = Path(path)
    return path if path.name == STORE_NAME else path / STORE_NAME


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


# --------------------------------------------------------------------------- reading


def _open_group(store: Path, mode: str) -> zarr.Group:
    return open_group(store, mode, LAYOUT)


# What a dataset made before backends were recorded was simulated on (`runner.backend`).
UNRECORDED_SIMULATION = {"backend": "mujoco", "device": "cpu"}


def same_simulation(stored: Mapping[str, Any] | None, asked: Mapping[str, Any]) -> bool:
    """Whether runs recorded as `stored` (None: before backends were recorded) and `asked` come
    from the same backend on the same device, so that they may share a dataset."""
    stored = stored or UNRECORDED_SIMULATION
    return all(stored.get(k) == asked.get(k) for k in ("backend", "device"))


@dataclass
class Dataset:
    """Read access to a dataset folder. Step arrays are read lazily, per-run arrays at once.

    Opening checks the commit record, every array's dtype, shape and committed rows, the
    episode ends and that every committed chunk file exists, then (unless `verify=False`, for
    a caller that has just verified it) decodes every chunk and compares every committed block
    with its checksum: every reader refuses damage as `marxbot-mj check` reports it."""

    path: Path
    group: zarr.Group
    runs: dict[str, np.ndarray]
    episode_ends: np.ndarray
    record: CommitRecord = field(repr=False)

    @classmethod
    def open(cls, path: str | Path, *, verify: bool = True) -> Dataset:
        store = _store_path(path)
        if not store.exists():
            raise DatasetError(
                f"{path} is not a dataset: no {STORE_NAME} inside "
                "(make one with `marxbot-mj generate --out DIR`)"
            )
        group = _open_group(store, mode="r")
        record = committed_record(store)
        check = layout_problems(store, group, record, LAYOUT)
        if check.problems:
            raise DatasetDamaged(store, check.problems)
        runs = {k: read_rows(store, group[f"meta/{k}"], 0, record.runs) for k in RUN_KEYS}
        dataset = cls(Path(path), group, runs, check.ends, record)
        if verify:
            dataset.verify()
        return dataset

    @property
    def store(self) -> Path:
        return _store_path(self.path)

    def verify(self) -> None:
        """Decode every committed chunk and compare every block with its checksum; raise
        DatasetDamaged naming each array, chunk and block that differs."""
        problems = content_problems(self.store, self.group, self.record, list(ARRAYS))
        if problems:
            raise DatasetDamaged(self.store, problems)

    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.group.attrs["config"])

    @property
    def simulation(self) -> dict[str, Any]:
        """The backend and device its runs were simulated on (`runner.backend.Simulator`)."""
        return dict(self.group.attrs.get("simulation") or UNRECORDED_SIMULATION)

    @property
    def complete(self) -> bool:
        return bool(self.group.attrs.get("complete", False))

    @property
    def num_runs(self) -> int:
        return len(self.episode_ends)

    @property
    def num_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def identity(self) -> str:
        """Names the content: the model hash, config and run count."""
        named = [self.attrs.get("model_hash"), self.config, self.num_runs]
        if not same_simulation(self.simulation, UNRECORDED_SIMULATION):  # as before, on MuJoCo
            named.append(self.simulation)
        text = _canonical(named)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def run_bounds(self, run: int) -> tuple[int, int]:
        start = int(self.episode_ends[run - 1]) if run > 0 else 0
        return start, int(self.episode_ends[run])

    def _rows(self, key: str, start: int, stop: int) -> np.ndarray:
        return read_rows(self.store, self.group[f"data/{key}"], start, stop)

    def run(self, run: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Per-step arrays of one run, (steps, ...)."""
        start, end = self.run_bounds(run)
        return {k: self._rows(k, start, end) for k in (keys or STEP_KEYS)}

    def step_run_index(self) -> np.ndarray:
        """(total_steps,) run index of every step row."""
        lengths = np.diff(np.concatenate([[0], self.episode_ends]))
        return np.repeat(np.arange(self.num_runs), lengths)

    def steps(
        self, split: str | None = None, keys: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """Per-step arrays of all runs in `split` (or all runs), concatenated in run order."""
        keys = list(keys or STEP_KEYS)
        unknown = set(keys) - set(STEP_KEYS)
        if unknown:
            raise DatasetError(f"unknown step keys {sorted(unknown)}; known: {list(STEP_KEYS)}")
        if split is None:
            return {k: self._rows(k, 0, self.num_steps) for k in keys}
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r}; choose one of {SPLITS}")
        mask = (self.runs["split"] == SPLITS.index(split))[self.step_run_index()]
        return {k: self._rows(k, 0, self.num_steps)[mask] for k in keys}


# --------------------------------------------------------------------------- checking


def check_dataset(path: str | Path) -> CheckReport:
    """Check everything `Dataset.open(path, verify=True)` checks and report every problem
    instead of raising (the core of `marxbot-mj check DATASET`). Raises DatasetError only for
    a folder that holds no marxbot-mj dataset of this version."""
    store = _store_path(path)
    if not store.exists():
        raise DatasetError(f"{path} is not a dataset: no {STORE_NAME} inside")
    return check_store(Path(path), store, LAYOUT)
