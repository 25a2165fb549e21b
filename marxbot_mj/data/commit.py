"""A dataset's commit record and block checksums: which rows are committed, published atomically.

The commit record is the attribute set of the zarr group `dataset.zarr/commit` (so any zarr v3
reader finds it), and the only thing a reader or a resume trusts about how many runs a dataset
holds. A block of runs is committed by writing all its array rows first, flushing them to disk,
then replacing `commit/zarr.json` in one atomic step (temporary file in the same folder, fsync,
`os.replace`, fsync of the folder). Arrays may be longer than the record says: the extra rows are
a block whose commit did not complete, and a resume cuts them off.

The record holds the SHA-256 of every committed block of every array, taken over the block's
rows as raw uncompressed little-endian C-order bytes in the array's dtype, so that
`marxbot_mj.data.check` finds changed bytes that still decode (zarr has no checksum of its
own).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import zarr

RECORD_GROUP = "commit"  # dataset.zarr/commit/zarr.json
RECORD_KIND = "marxbot-mj-commit-record"
CHECKSUM = "sha256"
_UNCHECKED_ATTRS = ("complete", "summary")  # the attributes finish() writes after the record


class DatasetError(ValueError):
    """A folder that is not a dataset, or one that does not fit the request."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: where (array, chunk key) and what."""

    where: str  # an array ("data/scan_distance"), "commit record" or "zarr.json"
    message: str
    chunk: str | None = None  # chunk key inside the array, e.g. "c/3/0"

    def __str__(self) -> str:
        place = f"{self.where} chunk {self.chunk}" if self.chunk else self.where
        return f"{place}: {self.message}"


class DatasetDamaged(DatasetError):
    """A dataset whose files contradict its commit record or checksums."""

    def __init__(self, store: Path, problems: Sequence[Problem]):
        self.store = Path(store)
        self.problems = list(problems)
        listed = "\n".join(f"  - {p}" for p in self.problems)
        folder = self.store.parent
        super().__init__(
            f"{self.store} is damaged:\n{listed}\n"
            f"`marxbot-mj check {folder}` lists all the damage; generate the dataset again "
            "(`marxbot-mj generate` with --overwrite replaces it)"
        )


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def attrs_digest(attrs: Mapping[str, Any]) -> str:
    """SHA-256 of the attributes fixed at creation (config, versions, model hash, format)."""
    fixed = {k: v for k, v in attrs.items() if k not in _UNCHECKED_ATTRS}
    return hashlib.sha256(_canonical(fixed).encode()).hexdigest()


def little_endian(values: np.ndarray) -> np.ndarray:
    values = np.ascontiguousarray(values)
    return values.astype(values.dtype.newbyteorder("<"), copy=False)


def digest(values: np.ndarray) -> str:
    """SHA-256 of rows as raw little-endian C-order bytes (the block checksum)."""
    return hashlib.sha256(little_endian(values)).hexdigest()


@dataclass(frozen=True)
class CommitRecord:
    """Committed runs and steps, the cumulative (run, step) end of every block, and each block's
    checksum per array ("data/<key>" arrays are cut at step ends, "meta/<key>" at run ends)."""

    runs: int
    steps: int
    block_runs: tuple[int, ...]
    block_steps: tuple[int, ...]
    digests: Mapping[str, tuple[str, ...]]
    attrs_sha256: str

    @classmethod
    def empty(cls, arrays: Iterable[str], attrs_sha256: str) -> CommitRecord:
        return cls(0, 0, (), (), {key: () for key in arrays}, attrs_sha256)

    def with_block(self, runs: int, steps: int, digests: Mapping[str, str]) -> CommitRecord:
        """This record plus one block of `runs` runs and `steps` steps."""
        if set(digests) != set(self.digests):
            raise ValueError(f"a block needs a checksum for each of {sorted(self.digests)}")
        return replace(
            self,
            runs=self.runs + runs,
            steps=self.steps + steps,
            block_runs=(*self.block_runs, self.runs + runs),
            block_steps=(*self.block_steps, self.steps + steps),
            digests={k: (*v, digests[k]) for k, v in self.digests.items()},
        )

    def rows(self, key: str) -> int:
        """Committed rows of array `key`."""
        return self.steps if key.startswith("data/") else self.runs

    def block_ends(self, key: str) -> tuple[int, ...]:
        return self.block_steps if key.startswith("data/") else self.block_runs

    def to_attributes(self) -> dict[str, Any]:
        body = {
            "kind": RECORD_KIND,
            "checksum": CHECKSUM,
            "runs": self.runs,
            "steps": self.steps,
            "block_runs": list(self.block_runs),
            "block_steps": list(self.block_steps),
            "digests": {k: list(v) for k, v in sorted(self.digests.items())},
            "attrs_sha256": self.attrs_sha256,
        }
        return {**body, "record_sha256": hashlib.sha256(_canonical(body).encode()).hexdigest()}

    @classmethod
    def from_attributes(cls, attrs: Mapping[str, Any]) -> CommitRecord:
        """The record, or ValueError saying what is wrong with it."""
        body = {k: v for k, v in attrs.items() if k != "record_sha256"}
        if body.get("kind") != RECORD_KIND or body.get("checksum") != CHECKSUM:
            raise ValueError(f"not a {RECORD_KIND} with {CHECKSUM} checksums")
        if hashlib.sha256(_canonical(body).encode()).hexdigest() != attrs.get("record_sha256"):
            raise ValueError("its own checksum does not match: it was changed or damaged")
        record = cls(
            runs=int(body["runs"]),
            steps=int(body["steps"]),
            block_runs=tuple(int(e) for e in body["block_runs"]),
            block_steps=tuple(int(e) for e in body["block_steps"]),
            digests={k: tuple(v) for k, v in body["digests"].items()},
            attrs_sha256=str(body["attrs_sha256"]),
        )
        record._check()
        return record

    def _check(self) -> None:
        blocks = len(self.block_runs)
        if len(self.block_steps) != blocks:
            raise ValueError("its block run and step ends differ in number")
        for name, ends, total in (
            ("run", self.block_runs, self.runs),
            ("step", self.block_steps, self.steps),
        ):
            if any(b <= a for a, b in zip((0, *ends), ends, strict=False)):
                raise ValueError(f"its block {name} ends are not strictly increasing")
            if (ends[-1] if ends else 0) != total:
                raise ValueError(f"its last block {name} end is not its {name} count {total}")
        for key, values in self.digests.items():
            if len(values) != blocks:
                raise ValueError(f"{key} has {len(values)} block checksums for {blocks} blocks")


def block_rows(
    steps: Mapping[str, np.ndarray],
    runs: Mapping[str, np.ndarray],
    offset: int,
    arrays: Mapping[str, tuple[tuple[int, ...], str]],
    ends_key: str,
) -> tuple[dict[str, np.ndarray], int, int]:
    """A block's rows per array path ("data/<step key>", "meta/<run key>") in the arrays'
    dtypes, and its run and step counts; `runs["length"]` are the runs' step counts, and the
    episode ends (`ends_key`) follow the `offset` committed steps."""
    if "length" not in runs:
        raise ValueError("append() needs runs['length'], the step count of each run")
    lengths = np.asarray(runs["length"], dtype=np.int64).reshape(-1)
    tables = {"data": steps, "meta": runs}
    missing = [k for k in arrays if k != ends_key and k.split("/")[1] not in tables[k[:4]]]
    if missing:
        raise ValueError(f"append() is missing {sorted(k.split('/')[1] for k in missing)}")
    if np.any(lengths < 1):
        raise ValueError("every run needs at least one step row (a run length is < 1)")
    block = {}
    for key, (shape, dtype) in arrays.items():
        prefix, name = key.split("/")
        values = offset + np.cumsum(lengths) if key == ends_key else tables[prefix][name]
        block[key] = np.ascontiguousarray(values, dtype=dtype)
        rows = int(lengths.sum()) if prefix == "data" else len(lengths)
        if block[key].shape != (rows, *shape):
            raise ValueError(
                f"append(): {key} has shape {block[key].shape}, expected {(rows, *shape)} "
                "(the run lengths add up to the step rows, one run row per run)"
            )
    return block, len(lengths), int(lengths.sum())


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold Ctrl-C until a block's commit is complete (in the main thread; elsewhere no signal
    arrives)."""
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


def record_path(store: Path) -> Path:
    return Path(store) / RECORD_GROUP / "zarr.json"


def read_record(store: Path) -> CommitRecord | None:
    """The store's commit record; None if it has none; DatasetDamaged if it is unreadable."""
    path = record_path(store)
    if not path.is_file():
        return None
    try:
        document = json.loads(path.read_bytes())
        return CommitRecord.from_attributes(document["attributes"])
    except (ValueError, KeyError, TypeError) as error:
        raise DatasetDamaged(
            store, [Problem("commit record", f"{path.name} is unreadable: {error}")]
        ) from None


def write_record(store: Path, record: CommitRecord) -> None:
    """Publish `record` atomically: readers see the old record or the new one, never a mix."""
    document = {"zarr_format": 3, "node_type": "group", "attributes": record.to_attributes()}
    write_atomic(record_path(store), json.dumps(document, indent=1).encode())


def write_atomic(path: Path, data: bytes) -> None:
    """Write a temporary file beside `path`, flush and fsync it, `os.replace` it onto `path`,
    then fsync the folder so the rename itself is on disk. (Datasets' records and checkpoints.)"""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(prefix=f"{path.name}.", suffix=".partial", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # as a plain file would be, not mkstemp's owner-only 0600
        with os.fdopen(fd, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise
    fsync_path(path.parent)


def remove_partial_files(store: Path) -> None:
    """Temporary files a killed writer left beside the commit record."""
    for leftover in record_path(store).parent.glob("*.partial"):
        leftover.unlink(missing_ok=True)


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes the names in it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def chunk_key(array: zarr.Array, index: int) -> str:
    """The store key (inside the array's folder) of the `index`-th chunk along axis 0; the other
    axes are one chunk each."""
    return array.metadata.encode_chunk_key((index,) + (0,) * (array.ndim - 1))


def chunk_file(store: Path, array: zarr.Array, index: int) -> Path:
    return Path(store) / array.path / chunk_key(array, index)


def sync_rows(store: Path, array: zarr.Array, start: int, stop: int) -> None:
    """fsync the files holding rows [start, stop) of `array` (its chunks and metadata) and the
    folders naming them, so a commit record written after them never outlives them."""
    rows = array.chunks[0]
    files = [chunk_file(store, array, i) for i in range(start // rows, math.ceil(stop / rows))]
    files.append(Path(store) / array.path / "zarr.json")
    for path in files:
        fsync_path(path)
    for folder in sorted({p.parent for p in files}):
        fsync_path(folder)


def holds_chunks(store: Path) -> bool:
    """Whether any array of the store has a chunk file (under the v3 default key encoding)."""
    return any(Path(store).glob("*/*/c"))
