"""Writing a dataset: blocks of whole runs appended and committed atomically (the commit record
of `data.commit`), the folder claimed and locked while written (`data.output`), a resume
verified against its checksums and cut back to its last commit. The layout written is
`data.dataset`'s."""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from marxbot_mj.data.check import content_problems, is_our_store, layout_problems
from marxbot_mj.data.commit import (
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
    read_record,
    remove_partial_files,
    sync_rows,
    write_record,
)
from marxbot_mj.data.dataset import (
    ARRAYS,
    ENTRIES,
    EPISODE_ENDS,
    FORMAT,
    LAYOUT,
    OWN_FILES,
    STORE_NAME,
    UNRECORDED_SIMULATION,
    VERSION,
    _canonical,
    _open_group,
    _store_path,
    same_simulation,
)
from marxbot_mj.data.output import OutputKind, claim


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


def _is_earlier_dataset(folder: Path) -> bool:
    """A dataset folder written before folders carried a manifest."""
    names = {p.name for p in folder.iterdir()}
    return names <= set(OWN_FILES) and is_our_store(folder / STORE_NAME, FORMAT)


DATASET_OUTPUT = OutputKind(
    "dataset", "generate", ENTRIES, resumable=True, legacy=_is_earlier_dataset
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
        # Checked and locked (held until finish() or close()); --overwrite removed the old one.
        self._output = claim(self.folder, DATASET_OUTPUT, overwrite=overwrite)
        self._closed = False
        try:
            self._failed: str | None = None  # why a commit failed: this writer appends no more
            if not (self._store.exists() and self._resume(attrs)):
                self._group, self._record = _create_store(self._store, attrs)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the folder to other writers (finish does; a writer that is dropped does
        too). What was committed stays committed."""
        if not self._closed:
            self._closed = True
            self._output.close()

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
        stored = group.attrs.get("simulation") or UNRECORDED_SIMULATION
        asked = attrs.get("simulation") or UNRECORDED_SIMULATION
        if not same_simulation(stored, asked):
            raise DatasetError(
                f"{self.folder} holds runs simulated on the {stored['backend']} backend "
                f"({stored.get('device')}); asked: {asked['backend']} ({asked.get('device')}). "
                "Runs of two backends never share a dataset: use the same --backend and "
                "--backend-device, or choose another --out (--overwrite replaces it)"
            )
        problems = layout_problems(self._store, group, record, LAYOUT).problems
        # Resumed runs go beside the committed ones: those are read against their checksums.
        problems = problems or content_problems(self._store, group, record, list(ARRAYS))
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
            self._output.finish()
        self.close()
