"""Run datasets: zarr v3 groups with episodes concatenated along the step axis.

Layout (documented for other tools in docs/DATASET.md)::

    DIR/dataset.zarr/
      zarr.json                  attrs: format, version, config, versions, model_hash, complete
      data/<step key>            (total_steps, ...) one row per control step, runs back to back
      meta/<run key>             (runs, ...) one row per run
      meta/episode_ends          (runs,) int64, exclusive end of each run in data/

`meta/episode_ends` is written last for every block of runs, so it is the commit record: rows of
data/ or meta/ beyond it belong to a block that was interrupted and are dropped on resume.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

FORMAT = "marxbot-mj-dataset"
VERSION = 2  # 2: scan_colour uint8 (was float32 in [0, 1])
STORE_NAME = "dataset.zarr"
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


def _chunk_rows(prefix: str, shape: tuple[int, ...]) -> int:
    """Rows per chunk: 8192 steps of a scan (6-18 MB raw); 65536 steps of the small per-step
    arrays, whose cost is per chunk; 4096 runs of the per-run arrays."""
    if prefix == "meta":
        return 4096
    return 8192 if shape and shape[0] == 180 else 65536


# lz4 compresses 4x and decompresses 4x faster than zstd level 1, for a file ~20 % larger: the
# writer shares the cores with the simulation, and training reads the file many times.
_COMPRESSOR = BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")
# Writing every chunk skips zarr's test of each for all-fill-value, a full pass over the data.
_WRITE_CONFIG = {"write_empty_chunks": True}


class DatasetError(ValueError):
    """A folder that is not a dataset, or one that does not fit the request."""


def split_assignment(n_runs: int, seed: int, fractions: Sequence[float] = (0.7, 0.15, 0.15)):
    """Split code per run: exact counts (train, validation, test) from a seeded permutation."""
    counts = [int(round(f * n_runs)) for f in fractions[:-1]]
    codes = np.full(n_runs, len(fractions) - 1, dtype=np.uint8)
    order = np.random.default_rng(np.random.SeedSequence([seed, 0x5B17])).permutation(n_runs)
    start = 0
    for code, count in enumerate(counts):
        codes[order[start : start + count]] = code
        start += count
    return codes


@contextlib.contextmanager
def _deferred_interrupt() -> Iterator[None]:
    """Hold Ctrl-C until a block of writes is complete, so no block is left half-written."""
    received: list[Any] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda *args: received.append(args))
    except ValueError:  # not the main thread: nothing to defer
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            raise KeyboardInterrupt


def _store_path(path: str | Path) -> Path:
    path = Path(path)
    return path if path.name == STORE_NAME else path / STORE_NAME


class DatasetWriter:
    """Appends blocks of complete runs; reopening a folder resumes after its last complete run."""

    def __init__(self, path: str | Path, attrs: dict[str, Any], *, overwrite: bool = False):
        self.folder = Path(path)
        store = _store_path(path)
        if store.exists() and overwrite:
            shutil.rmtree(store)
        if store.exists():
            self._group = _open_group(store, mode="r+")
            stored = self._group.attrs.get("config")
            if _canonical(stored) != _canonical(attrs.get("config")):
                raise DatasetError(
                    f"{self.folder} holds a dataset made with another config; "
                    "pass --overwrite to replace it or choose another --out"
                )
            self._truncate_to_committed()
        else:
            if self.folder.exists() and any(p.name != STORE_NAME for p in self.folder.iterdir()):
                if not (self.folder / "summary.json").exists():
                    raise DatasetError(
                        f"{self.folder} already holds files that are not a dataset; "
                        "choose an empty or new --out folder"
                    )
            self.folder.mkdir(parents=True, exist_ok=True)
            self._group = zarr.open_group(store, mode="w")
            for prefix, keys in (("data", STEP_KEYS), ("meta", RUN_KEYS)):
                for name, (shape, dtype, _) in keys.items():
                    self._group.create_array(
                        f"{prefix}/{name}",
                        shape=(0, *shape),
                        chunks=(_chunk_rows(prefix, shape), *shape),
                        dtype=dtype,
                        compressors=_COMPRESSOR,
                    )
            self._group.create_array("meta/episode_ends", shape=(0,), chunks=(4096,), dtype="int64")
            self._group.attrs.update({**attrs, "format": FORMAT, "version": VERSION})
            self._group.attrs["complete"] = False

    @property
    def completed_runs(self) -> int:
        return int(self._group["meta/episode_ends"].shape[0])

    def _truncate_to_committed(self) -> None:
        ends = self._group["meta/episode_ends"]
        n_runs = ends.shape[0]
        n_steps = int(ends[n_runs - 1]) if n_runs else 0
        for name, (shape, _, _) in STEP_KEYS.items():
            self._group[f"data/{name}"].resize((n_steps, *shape))
        for name, (shape, _, _) in RUN_KEYS.items():
            self._group[f"meta/{name}"].resize((n_runs, *shape))

    def append(self, steps: dict[str, np.ndarray], runs: dict[str, np.ndarray]) -> None:
        """Append whole runs: `steps` rows run after run, `runs` one row per run."""
        lengths = np.asarray(runs.pop("length"), dtype=np.int64)
        missing = (set(STEP_KEYS) - set(steps)) | (set(RUN_KEYS) - set(runs))
        if missing:
            raise ValueError(f"append() is missing {sorted(missing)}")
        if int(lengths.sum()) != len(steps["scan_distance"]):
            raise ValueError("run lengths do not add up to the number of step rows")
        ends = self._group["meta/episode_ends"]
        offset = int(ends[ends.shape[0] - 1]) if ends.shape[0] else 0
        with _deferred_interrupt():
            for prefix, keys, values in (("data", STEP_KEYS, steps), ("meta", RUN_KEYS, runs)):
                for name in keys:
                    array = self._group[f"{prefix}/{name}"].with_config(_WRITE_CONFIG)
                    array.append(np.asarray(values[name]))
            ends.append(offset + np.cumsum(lengths))

    def finish(self, summary: dict[str, Any]) -> None:
        with _deferred_interrupt():
            self._group.attrs["summary"] = summary
            self._group.attrs["complete"] = True


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def _open_group(store: Path, mode: str) -> zarr.Group:
    try:
        group = zarr.open_group(store, mode=mode)
    except Exception as error:  # zarr raises several types for a folder that is not a group
        raise DatasetError(f"{store} is not a marxbot-mj dataset ({error})") from None
    if group.attrs.get("format") != FORMAT:
        raise DatasetError(f"{store} is a zarr group but not a marxbot-mj dataset")
    if group.attrs.get("version") != VERSION:
        raise DatasetError(
            f"{store} is a version {group.attrs.get('version')} dataset; this marxbot-mj reads "
            f"version {VERSION}: generate it again (--overwrite replaces it)"
        )
    return group


@dataclass
class Dataset:
    """Read access to a dataset folder. Step arrays are read lazily, per-run arrays at once."""

    path: Path
    group: zarr.Group
    runs: dict[str, np.ndarray]
    episode_ends: np.ndarray

    @classmethod
    def open(cls, path: str | Path) -> Dataset:
        store = _store_path(path)
        if not store.exists():
            raise DatasetError(
                f"{path} is not a dataset: no {STORE_NAME} inside "
                "(make one with `marxbot-mj generate --out DIR`)"
            )
        group = _open_group(store, mode="r")
        ends = group["meta/episode_ends"][:]
        n = len(ends)
        runs = {name: group[f"meta/{name}"][:n] for name in RUN_KEYS}
        return cls(Path(path), group, runs, ends)

    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.group.attrs["config"])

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
        import hashlib

        text = _canonical([self.attrs.get("model_hash"), self.config, self.num_runs])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def run_bounds(self, run: int) -> tuple[int, int]:
        start = int(self.episode_ends[run - 1]) if run > 0 else 0
        return start, int(self.episode_ends[run])

    def run(self, run: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Per-step arrays of one run, (steps, ...)."""
        start, end = self.run_bounds(run)
        return {k: self.group[f"data/{k}"][start:end] for k in (keys or STEP_KEYS)}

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
            return {k: self.group[f"data/{k}"][: self.num_steps] for k in keys}
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r}; choose one of {SPLITS}")
        mask = (self.runs["split"] == SPLITS.index(split))[self.step_run_index()]
        return {k: self.group[f"data/{k}"][: self.num_steps][mask] for k in keys}
