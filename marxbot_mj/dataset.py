"""Run datasets: zarr v3 groups with episodes concatenated along the step axis.

Layout (documented for other tools in docs/DATASET.md)::

    DIR/dataset.zarr/
      zarr.json                  attrs: format, version, config, versions, model_hash, complete
      data/<step key>            (total_steps, ...) one row per control step, runs back to back
      meta/<run key>             (runs, ...) one row per run
      meta/episode_ends          (runs,) int64, exclusive end of each run in data/
      commit/zarr.json           the commit record: committed runs and steps, block checksums

A block of runs is committed by writing all its rows, then atomically replacing the commit
record (`marxbot_mj.dataset_commit`): readers and resumes trust the record, so rows beyond it
belong to a block that was interrupted, and a resume cuts them off. Opening a dataset checks
its layout against the record; `Dataset.verify` and `check_dataset` also check every block's
checksum (`marxbot_mj.dataset_check`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from marxbot_mj.dataset_check import (
    CheckReport,
    Layout,
    check_store,
    committed_record,
    content_problems,
    foreign_files,
    is_our_store,
    layout_problems,
    open_group,
    read_rows,
)
from marxbot_mj.dataset_commit import (
    LOCK_NAME,
    CommitRecord,
    DatasetDamaged,
    DatasetError,
    Problem,
    attrs_digest,
    block_rows,
    deferred_interrupt,
    digest,
    fsync_path,
    holds_chunks,
    lock_folder,
    read_record,
    remove_partial_files,
    sync_rows,
    write_record,
)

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
    "DatasetWriter",
    "Problem",
    "check_dataset",
    "split_assignment",
]

FORMAT = "marxbot-mj-dataset"
VERSION = 3  # 3: commit record with block checksums; 2: scan_colour uint8 (was float32)
STORE_NAME = "dataset.zarr"
# Everything marxbot-mj writes into a dataset folder (generate, plot_dataset, record_dataset):
# a folder holding anything else is not ours, and no command writes a dataset into it.
OWN_FILES = (STORE_NAME, "summary.json", "figures", "recordings", "pending", LOCK_NAME)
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


def _chunk_rows(prefix: str, shape: tuple[int, ...]) -> int:
    """Rows per chunk: 8192 steps of a scan (6-18 MB raw); 65536 steps of the small per-step
    arrays, whose cost is per chunk; 4096 runs of the per-run arrays."""
    if prefix == "meta":
        return 4096
    return 8192 if shape and shape[0] == 180 else 65536


# lz4 compresses 4x and decompresses 4x faster than zstd level 1, for a file ~20 % larger: the
# writer shares the cores with the simulation, and training reads the file many times.
_COMPRESSOR = BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")
_HELPERS = 4  # threads hashing a block and fsyncing its files while zarr writes it
# Writing every chunk skips zarr's test of each for all-fill-value, a full pass over the data.
_WRITE_CONFIG = {"write_empty_chunks": True}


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


# --------------------------------------------------------------------------- folders we own


def _refuse_foreign_files(folder: Path) -> None:
    """A folder receives a dataset only if it holds nothing but what our commands write."""
    if folder.exists() and not folder.is_dir():
        raise DatasetError(f"{folder} is a file, not a folder; choose a new --out folder")
    foreign = foreign_files(folder, OWN_FILES)
    if foreign:
        listed = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if foreign[5:] else "")
        raise DatasetError(
            f"{folder} is not a dataset folder: it holds {listed}, which marxbot-mj does not "
            f"write there (a dataset folder holds only {', '.join(OWN_FILES)}); "
            "choose an empty or new --out folder"
        )


def _remove_store(store: Path) -> None:
    """Delete our dataset store, and nothing else: its root zarr.json (the format marker) goes
    last, so an interrupted removal leaves a store that is still recognisably ours."""
    if not is_our_store(store, FORMAT):
        raise DatasetError(
            f"{store} is not a marxbot-mj dataset (its zarr.json has no format {FORMAT!r}); "
            "refusing to delete it: move it away yourself or choose another --out"
        )
    for child in store.iterdir():
        if child.name == "zarr.json":
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    (store / "zarr.json").unlink()
    store.rmdir()


# --------------------------------------------------------------------------- writing


def _create_store(store: Path, attrs: Mapping[str, Any]) -> tuple[zarr.Group, CommitRecord]:
    """The empty arrays, then the empty commit record. The root zarr.json is written first, with
    the format marker, so even a store whose creation was interrupted is recognisably ours."""
    group = zarr.create_group(
        store, attributes={**attrs, "format": FORMAT, "version": VERSION, "complete": False}
    )
    for key, (shape, dtype) in ARRAYS.items():
        prefix = key.split("/")[0]
        group.create_array(
            key,
            shape=(0, *shape),
            chunks=(_chunk_rows(prefix, shape), *shape),
            dtype=dtype,
            compressors=_COMPRESSOR if key != EPISODE_ENDS else "auto",
        )
    fsync_path(store / "zarr.json")
    stored = dict(zarr.open_group(store, mode="r").attrs)
    record = CommitRecord.empty(ARRAYS, attrs_digest(stored))
    write_record(store, record)
    return group, record


class DatasetWriter:
    """Appends blocks of complete runs, each committed atomically; reopening a folder resumes
    after its last committed run."""

    def __init__(self, path: str | Path, attrs: dict[str, Any], *, overwrite: bool = False):
        self._store = _store_path(path)
        self.folder = self._store.parent
        _refuse_foreign_files(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = lock_folder(self.folder)  # held until finish() or close()
        try:
            if overwrite and (self._store.exists() or self._store.is_symlink()):
                _remove_store(self._store)
            self._failed: str | None = None  # why a commit failed: this writer appends no more
            if not (self._store.exists() and self._resume(attrs)):
                self._group, self._record = _create_store(self._store, attrs)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the folder to other writers (finish does; a writer that is dropped does
        too). What was committed stays committed."""
        self._lock.close()

    def _resume(self, attrs: Mapping[str, Any]) -> bool:
        """Reopen the store and cut off any uncommitted rows; False if its creation had been
        interrupted (no record, no data), so it was removed and is to be created again."""
        group = _open_group(self._store, mode="r+")
        record = read_record(self._store)
        if record is None:
            if holds_chunks(self._store):
                missing = Problem("commit record", "missing, yet the arrays hold data")
                raise DatasetDamaged(self._store, [missing])
            _remove_store(self._store)
            return False
        # The expert's parameters too: the same expert name with other gains (an older release)
        # would otherwise add runs of another law to the same dataset.
        for part, kind in (("config", "config"), ("expert_parameters", "expert's parameters")):
            stored, asked = group.attrs.get(part) or {}, attrs.get(part) or {}
            if _canonical(stored) != _canonical(asked):
                differ = sorted(k for k in {*stored, *asked} if stored.get(k) != asked.get(k))
                what = ", ".join(
                    f"{k} {stored.get(k)!r} there, {asked.get(k)!r} asked" for k in differ
                )
                raise DatasetError(
                    f"{self.folder} holds a dataset made with another {kind} ({what}); "
                    "pass --overwrite to replace it or choose another --out"
                )
        problems = layout_problems(self._store, group, record, LAYOUT).problems
        if problems:
            raise DatasetDamaged(self._store, problems)
        self._group, self._record = group, record
        self._truncate_to_committed()
        remove_partial_files(self._store)
        return True

    @property
    def completed_runs(self) -> int:
        return self._record.runs

    def _truncate_to_committed(self) -> None:
        """Cut every array back to its committed rows (zarr deletes only the chunks wholly
        beyond them; chunks holding committed rows are not rewritten)."""
        for key in ARRAYS:
            array = self._group[key]
            rows = self._record.rows(key)
            if array.shape[0] > rows:
                array.resize((rows, *array.shape[1:]))

    def append(self, steps: Mapping[str, np.ndarray], runs: Mapping[str, np.ndarray]) -> None:
        """Append and commit whole runs: `steps` rows run after run, `runs` one row per run plus
        "length", each run's step count. Helper threads hash the rows while zarr writes them."""
        if self._failed:
            raise DatasetError(
                f"a commit to {self._store} failed ({self._failed}); no later block may follow "
                "it: reopen the dataset (run the same command again) to resume after run "
                f"{self._record.runs}"
            )
        block, n_runs, n_steps = block_rows(steps, runs, self._record.steps, ARRAYS, EPISODE_ENDS)
        if n_runs == 0:
            return
        with deferred_interrupt(), ThreadPoolExecutor(_HELPERS) as helpers:
            try:
                digests = {key: helpers.submit(digest, values) for key, values in block.items()}
                synced = self._write_block(block, helpers)
                checksums = {key: future.result() for key, future in digests.items()}
                record = self._record.with_block(n_runs, n_steps, checksums)
                for future in synced:
                    future.result()
                write_record(self._store, record)  # the commit
            except BaseException as error:
                self._failed = f"{type(error).__name__}: {error}"
                self.close()  # this writer appends no more: the folder may be reopened
                raise
        self._record = record

    def _write_block(
        self, block: Mapping[str, np.ndarray], helpers: ThreadPoolExecutor
    ) -> list[Future]:
        """All the block's rows (episode ends last); each array's files are fsynced by a helper
        thread while the next array is written."""
        synced = []
        for key, values in block.items():
            array = self._group[key].with_config(_WRITE_CONFIG)
            start = self._record.rows(key)
            array.append(values)
            synced.append(helpers.submit(sync_rows, self._store, array, start, start + len(values)))
        return synced

    def finish(self, summary: dict[str, Any]) -> None:
        if self._failed:
            raise DatasetError(f"a commit to {self._store} failed ({self._failed}): not finished")
        with deferred_interrupt():
            self._group.attrs.update({"summary": summary, "complete": True})
            fsync_path(self._store / "zarr.json")
        self.close()


# --------------------------------------------------------------------------- reading


def _open_group(store: Path, mode: str) -> zarr.Group:
    return open_group(store, mode, LAYOUT)


@dataclass
class Dataset:
    """Read access to a dataset folder. Step arrays are read lazily, per-run arrays at once.

    Opening checks the commit record, every array's dtype, shape and committed rows, the
    episode ends and that every committed chunk file exists (cheap: no step data is read);
    `verify()` (or `open(..., verify=True)`) also decodes every chunk and compares every
    committed block with its checksum."""

    path: Path
    group: zarr.Group
    runs: dict[str, np.ndarray]
    episode_ends: np.ndarray
    record: CommitRecord = field(repr=False)

    @classmethod
    def open(cls, path: str | Path, *, verify: bool = False) -> Dataset:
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
        text = _canonical([self.attrs.get("model_hash"), self.config, self.num_runs])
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
