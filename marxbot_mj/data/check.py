"""Checks of a dataset store: whether it is ours, and its damage against its commit record.

Two levels: `layout_problems` reads no step data (array dtypes and shapes, committed rows,
episode ends, every committed chunk file present and of the size its blosc header records,
attributes unchanged), so `Dataset.open` runs it every time; `content_problems` decodes every
committed chunk once and compares every block with its SHA-256 (`Dataset.verify`,
`check_dataset`). Both return `Problem`s naming the array and chunk, rather than raising at the
first, so a report lists all the damage.

zarr reads a missing chunk file as fill values, silently; so the chunk files are looked up in
the store itself, under zarr v3's default chunk key encoding (`data/<key>/c/<i>/0`, one key
part per axis; only the step or run axis has more than one chunk).
"""

from __future__ import annotations

import bisect
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from marxbot_mj.data.commit import (
    CHECKSUM,
    CommitRecord,
    DatasetDamaged,
    DatasetError,
    Problem,
    attrs_digest,
    chunk_file,
    chunk_key,
    little_endian,
    read_record,
    record_path,
)

Arrays = Mapping[str, tuple[tuple[int, ...], str]]  # array path: (trailing shape, dtype)
_BLOSC_HEADER = 16  # bytes; 12-15 hold the frame's compressed size, little-endian


@dataclass(frozen=True)
class Layout:
    """What a store of this format holds: its format marker and version, its arrays (written in
    this order), and the array of episode ends."""

    format: str
    version: int
    arrays: Arrays
    ends_key: str


def open_group(store: Path, mode: str, layout: Layout) -> zarr.Group:
    """The store's root group, if it carries our format marker and version."""
    try:
        group = zarr.open_group(store, mode=mode)
    except Exception as error:  # zarr raises several types for a folder that is not a group
        raise DatasetError(f"{store} is not a marxbot-mj dataset ({error})") from None
    if group.attrs.get("format") != layout.format:
        raise DatasetError(f"{store} is a zarr group but not a marxbot-mj dataset")
    if group.attrs.get("version") != layout.version:
        raise DatasetError(
            f"{store} is a version {group.attrs.get('version')} dataset; this marxbot-mj reads "
            f"version {layout.version}: generate it again (--overwrite replaces it)"
        )
    return group


def committed_record(store: Path) -> CommitRecord:
    """The store's commit record; DatasetDamaged if it is missing or unreadable."""
    record = read_record(store)
    if record is None:
        missing = Problem("commit record", f"{record_path(store)} is missing")
        raise DatasetDamaged(store, [missing])
    return record


def is_our_store(store: Path, format_marker: str) -> bool:
    """A folder (not a link) whose zarr.json is a group whose attrs carry `format_marker`."""
    if store.is_symlink() or not store.is_dir():
        return False
    try:
        metadata = json.loads((store / "zarr.json").read_bytes())
        return (
            metadata["node_type"] == "group" and metadata["attributes"]["format"] == format_marker
        )
    except (OSError, ValueError, KeyError, TypeError):
        return False


def foreign_files(folder: Path, own: Sequence[str]) -> list[str]:
    """Names in `folder` (if it exists) that are not in `own`, sorted."""
    return sorted(p.name for p in folder.iterdir() if p.name not in own) if folder.is_dir() else []


def read_rows(store: Path, array: zarr.Array, start: int, stop: int) -> np.ndarray:
    """Rows [start, stop) of `array`; chunks that do not decode are a DatasetDamaged naming the
    array and each bad chunk, not a codec traceback."""
    try:
        return array[start:stop]
    except Exception as error:  # blosc and the other codecs raise RuntimeError, ValueError...
        rows = array.chunks[0]
        chunks = range(start // rows, math.ceil(stop / rows))
        problems = [p for i in chunks if (p := _decode_problem(array, i)) is not None]
        where = _chunk_span(array, start, stop)
        fallback = Problem(array.path, f"rows {start}-{stop - 1} do not decode ({error})", where)
        raise DatasetDamaged(store, problems or [fallback]) from error


def _decode_problem(array: zarr.Array, index: int) -> Problem | None:
    rows = array.chunks[0]
    try:
        array[index * rows : min((index + 1) * rows, array.shape[0])]
    except Exception as error:
        return Problem(array.path, f"does not decode ({error})", chunk_key(array, index))
    return None


def _chunk_span(array: zarr.Array, start: int, stop: int) -> str:
    rows = array.chunks[0]
    first, last = chunk_key(array, start // rows), chunk_key(array, max(stop - 1, 0) // rows)
    return first if first == last else f"{first} to {last}"


def _chunk_file_problem(store: Path, array: zarr.Array, index: int) -> Problem | None:
    """A chunk file that is missing (zarr would read fill values), or, for blosc chunks, whose
    size is not the one its header records. Blosc stores incompressible data as a plain copy and
    decodes a truncated copy without an error, so the size is the one check that sees it."""
    path, key = chunk_file(store, array, index), chunk_key(array, index)
    rows = array.chunks[0]
    if not path.is_file():
        message = (
            f"chunk file missing (rows {index * rows}-{(index + 1) * rows - 1}; "
            "zarr would read them as fill values)"
        )
        return Problem(array.path, message, key)
    if not isinstance(array.metadata.codecs[-1], BloscCodec):
        return None
    with path.open("rb") as file:  # size and header of one file, even if a writer replaces it
        size, header = os.fstat(file.fileno()).st_size, file.read(_BLOSC_HEADER)
    recorded = int.from_bytes(header[12:16], "little") if len(header) == _BLOSC_HEADER else None
    if recorded != size:
        said = "no" if recorded is None else f"{recorded} bytes in"
        message = f"is {size} bytes, {said} its blosc header: truncated or overwritten"
        return Problem(array.path, message, key)
    return None


def _array_problems(
    store: Path, group: zarr.Group, key: str, spec: tuple[tuple[int, ...], str], rows: int
) -> list[Problem]:
    """Array `key` exists with its dtype and shape, holds its `rows` committed rows, and has a
    chunk file for each of them."""
    shape, dtype = spec
    try:
        array = group[key]
    except KeyError:
        return [Problem(key, "the array is missing")]
    if not isinstance(array, zarr.Array):
        return [Problem(key, "is a group, not an array")]
    if array.dtype != np.dtype(dtype) or array.shape[1:] != shape:
        found = f"{array.dtype} {array.shape[1:]}"
        return [Problem(key, f"is {found}, expected {dtype} {shape}")]
    if array.shape[0] < rows:
        return [Problem(key, f"has {array.shape[0]} rows; the commit record commits {rows}")]
    chunks = range(math.ceil(rows / array.chunks[0]))
    return [p for i in chunks if (p := _chunk_file_problem(store, array, i)) is not None]


def _ends_problems(ends: np.ndarray, record: CommitRecord, where: str) -> list[Problem]:
    """Episode ends strictly increasing, positive, ending at the committed step count and at
    each block's step end."""
    if len(ends) == 0:
        return []
    if ends[0] < 1:
        return [Problem(where, f"run 0 ends at row {ends[0]}; episode ends must be positive")]
    falls = np.flatnonzero(np.diff(ends) <= 0)
    if len(falls):
        i = int(falls[0]) + 1
        message = f"not strictly increasing: run {i} ends at row {ends[i]}, run {i - 1} at"
        return [Problem(where, f"{message} {ends[i - 1]}")]
    if ends[-1] != record.steps:
        message = f"the last run ends at row {ends[-1]}; the commit record commits {record.steps}"
        return [Problem(where, message)]
    at_blocks = ends[np.asarray(record.block_runs, dtype=np.int64) - 1]
    if not np.array_equal(at_blocks, record.block_steps):
        return [Problem(where, "the runs' ends disagree with the commit record's block ends")]
    return []


@dataclass
class LayoutCheck:
    """`layout_problems`' findings: the problems, the committed episode ends (None if they
    could not be read), and the arrays whose committed rows cannot be read at all."""

    problems: list[Problem]
    ends: np.ndarray | None
    unreadable: set[str]


def layout_problems(
    store: Path, group: zarr.Group, record: CommitRecord, layout: Layout
) -> LayoutCheck:
    """What makes the committed rows unreadable or inconsistent, found without reading the step
    data."""
    problems = []
    if set(record.digests) != set(layout.arrays):
        message = f"has checksums for {sorted(record.digests)}, expected {sorted(layout.arrays)}"
        problems.append(Problem("commit record", message))
    if attrs_digest(group.attrs) != record.attrs_sha256:
        message = "its attributes (config, versions, model_hash) changed after it was written"
        problems.append(Problem("zarr.json", message))
    unreadable = set()
    for key, spec in layout.arrays.items():
        found = _array_problems(store, group, key, spec, record.rows(key))
        unreadable |= {p.where for p in found if p.chunk is None}
        problems += found
    ends = None
    if layout.ends_key not in unreadable:
        try:
            ends = read_rows(store, group[layout.ends_key], 0, record.runs)
            problems += _ends_problems(ends, record, layout.ends_key)
        except DatasetDamaged as damage:
            problems += damage.problems
    return LayoutCheck(problems, ends, unreadable)


def content_problems(
    store: Path, group: zarr.Group, record: CommitRecord, keys: Sequence[str]
) -> list[Problem]:
    """Every committed block of the arrays `keys` decoded and compared with its checksum, the
    arrays on all cores (blosc and hashlib release the GIL), the problems in `keys` order."""

    def verify(key: str) -> list[Problem]:
        return verify_array(store, group[key], record.block_ends(key), record.digests[key])

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return [problem for found in pool.map(verify, keys) for problem in found]


def verify_array(
    store: Path, array: zarr.Array, ends: Sequence[int], expected: Sequence[str]
) -> list[Problem]:
    """Problems of the committed blocks ending at rows `ends` of `array`, read chunk by chunk
    (each chunk decoded once, memory one chunk): missing chunk files, chunks that do not decode,
    blocks whose SHA-256 is not `expected`. A block touching a bad chunk is reported through
    the chunk only."""
    total, rows = (ends[-1] if ends else 0), array.chunks[0]
    starts = [0, *ends[:-1]]
    hashers = [hashlib.sha256() for _ in ends]
    unreadable = [False] * len(ends)
    problems = []
    for index in range(math.ceil(total / rows)):
        low, high = index * rows, min((index + 1) * rows, total)
        blocks = range(bisect.bisect_right(ends, low), bisect.bisect_left(ends, high) + 1)
        values, problem = _read_chunk(store, array, index, low, high)
        if problem is not None:
            problems.append(problem)
            for block in blocks:
                unreadable[block] = True
            continue
        for block in blocks:
            hashers[block].update(values[max(starts[block], low) - low : ends[block] - low])
    for block, hasher in enumerate(hashers):
        if not unreadable[block] and hasher.hexdigest() != expected[block]:
            message = (
                f"block {block} (rows {starts[block]}-{ends[block] - 1}, chunks "
                f"{_chunk_span(array, starts[block], ends[block])}) does not match its "
                f"{CHECKSUM}: its data changed after it was committed"
            )
            problems.append(Problem(array.path, message))
    return problems


def _read_chunk(
    store: Path, array: zarr.Array, index: int, low: int, high: int
) -> tuple[np.ndarray | None, Problem | None]:
    """Rows [low, high) of chunk `index` as little-endian bytes, or what keeps them unread."""
    problem = _chunk_file_problem(store, array, index)
    if problem is not None:
        return None, problem
    try:
        return little_endian(array[low:high]), None
    except Exception as error:  # a truncated or corrupted chunk: blosc's RuntimeError...
        return None, Problem(array.path, f"does not decode ({error})", chunk_key(array, index))


@dataclass
class CheckReport:
    """What `marxbot_mj.data.dataset.check_dataset` found: the committed runs, steps and blocks
    (None when the commit record is unreadable), whether generation finished, every problem."""

    path: Path
    runs: int | None
    steps: int | None
    blocks: int | None
    complete: bool
    problems: list[Problem]
    seconds: float

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        counts = "? runs" if self.runs is None else f"{self.runs} runs, {self.steps} steps"
        blocks = "" if self.blocks is None else f" in {self.blocks} blocks"
        lines = [f"{self.path}: {counts}{blocks}, {'complete' if self.complete else 'unfinished'}"]
        lines += [f"  problem: {p}" for p in self.problems]
        verdict = "intact" if self.ok else f"DAMAGED ({len(self.problems)} problems)"
        lines.append(f"{verdict}; checked in {self.seconds:.2f} s")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "runs": self.runs,
            "steps": self.steps,
            "blocks": self.blocks,
            "complete": self.complete,
            "ok": self.ok,
            "problems": [str(p) for p in self.problems],
            "seconds": round(self.seconds, 3),
        }


def check_store(path: Path, store: Path, layout: Layout) -> CheckReport:
    """Every problem of the dataset store `store` (of the folder `path`), listed, not raised;
    DatasetError only for a store that is not ours or of another version."""
    started = time.perf_counter()
    group = open_group(store, "r", layout)
    record, problems = None, []
    try:
        record = committed_record(store)
    except DatasetDamaged as damage:
        problems = damage.problems
    if record is not None:
        check = layout_problems(store, group, record, layout)
        readable = [key for key in layout.arrays if key not in check.unreadable]
        problems = check.problems + content_problems(store, group, record, readable)
        problems += _complete_problems(group, record)
    return CheckReport(
        path=path,
        runs=None if record is None else record.runs,
        steps=None if record is None else record.steps,
        blocks=None if record is None else len(record.block_runs),
        complete=bool(group.attrs.get("complete", False)),
        problems=list(dict.fromkeys(problems)),  # a missing chunk is found by both passes
        seconds=time.perf_counter() - started,
    )


def _complete_problems(group: zarr.Group, record: CommitRecord) -> list[Problem]:
    planned = (group.attrs.get("config") or {}).get("runs")
    if group.attrs.get("complete") and isinstance(planned, int) and planned != record.runs:
        message = f"marked complete with {record.runs} runs, but its config plans {planned}"
        return [Problem("zarr.json", message)]
    return []
