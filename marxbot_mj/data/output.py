"""The one rule for everything a command writes (docs/RELIABILITY.md).

A command writes into `--out` only if it is new, empty, or an earlier output of the same kind,
recognised by the manifest the command wrote there (`manifest.json`: kind, command, the
top-level entries it owns and, once finished, every file it wrote). `--overwrite` removes
only what that manifest lists; a file the command did not write is never touched. Every check
runs before the first byte is written. While a command writes, the folder is locked: an
`flock` on `writer.lock`, which dies with its process however it ends, so no stale lock can
stay; a second writer is refused with the first one's PID and command.

A one-file output (an HDF5 export) cannot hold a manifest: its writer recognises its own file
(`is_ours`), and the lock is the sibling `.NAME.lock`.

A command that holds a folder and lets one of its stages write there too (`generate` and its
dataset writer) claims it `nestable`: the stage's claim then shares the command's. Any other
second claim, in this process or another, is refused by the lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import fnmatch
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from marxbot_mj.data.provenance import command_line

MANIFEST_NAME = "manifest.json"
LOCK_NAME = "writer.lock"
FORMAT = "marxbot-mj-output"
_ADMIN = (MANIFEST_NAME, LOCK_NAME)


class OutputError(ValueError):
    """An output path that may not be written as asked; the message names the fix."""


@dataclass(frozen=True)
class OutputKind:
    """What one command writes. `entries`: the top-level names it may write (glob patterns,
    as `round_*`); `resumable`: a
    second run continues an earlier output (checking its settings itself) instead of refusing
    it; `legacy`: recognises an output written before manifests existed."""

    name: str
    command: str
    entries: tuple[str, ...]
    resumable: bool = False
    legacy: Callable[[Path], bool] | None = None


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest in `folder`, or None where there is none; one that does not read is refused."""
    path = folder / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise OutputError(
            f"{path} does not read as a marxbot-mj manifest ({error}); move the folder away or "
            "choose another --out"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise OutputError(
            f"{path} is not a marxbot-mj manifest: {folder} was not written by marxbot-mj; "
            "choose another --out"
        )
    return manifest


def _listed(names: list[str], limit: int = 5) -> str:
    more = f" and {len(names) - limit} more" if names[limit:] else ""
    return ", ".join(names[:limit]) + more


def plan(folder: Path, kind: OutputKind, *, overwrite: bool) -> tuple[str, dict | None]:
    """What claiming `folder` for `kind` would do — "new", "resume" or "replace" — and the
    earlier manifest; refuses with an OutputError naming the fix. Writes nothing."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder} is a file, not a folder; choose a new --out folder")
    if not folder.exists():
        return "new", None
    names = sorted(p.name for p in folder.iterdir() if p.name not in _ADMIN)
    manifest = read_manifest(folder)
    if manifest is None:
        if not names:
            return "new", None
        if kind.legacy is not None and kind.legacy(folder):
            entries = [n for n in names if _matches(n, kind.entries)]
            manifest = {"kind": kind.name, "command": "an earlier marxbot-mj", "complete": True,
                        "entries": entries, "files": _files(folder, entries)}  # fmt: skip
        else:
            raise OutputError(
                f"{folder} holds files that `marxbot-mj {kind.command}` did not write "
                f"({_listed(names)}); choose an empty or new --out"
            )
    if manifest.get("kind") != kind.name:
        raise OutputError(
            f"{folder} holds a {manifest.get('kind')} (written by `{manifest.get('command')}`); "
            f"`marxbot-mj {kind.command}` will not write into it: choose another --out"
        )
    owned = manifest.get("entries", [])
    theirs = [n for n in names if _matches(n, kind.entries) and not _matches(n, owned)]
    if theirs:
        raise OutputError(
            f"{folder} holds {_listed(theirs)}, which marxbot-mj did not write there; move "
            f"{'it' if len(theirs) == 1 else 'them'} away or choose another --out"
        )
    if overwrite:
        return "replace", manifest
    if kind.resumable:
        return "resume", manifest
    if not manifest.get("complete"):
        return "replace", manifest  # an interrupted output of ours: nothing in it is finished
    raise OutputError(
        f"{folder} already holds a {kind.name} (from `{manifest.get('command')}`): pass "
        "--overwrite to replace it (only the files it wrote are replaced) or choose another --out"
    )


def _matches(name: str, entries: list[str] | tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatchcase(name, entry) for entry in entries)


def _present(folder: Path, entries: list[str]) -> list[Path]:
    """The top-level paths of `folder` that `entries` (names or patterns) name."""
    return sorted(p for p in folder.iterdir() if _matches(p.name, entries))


def _files(folder: Path, entries: list[str]) -> list[str]:
    """Every file under the top-level `entries` of `folder`, relative, sorted."""
    found = []
    for path in _present(folder, entries):
        if path.is_file() or path.is_symlink():
            found.append(path.name)
        elif path.is_dir():
            found += [p.relative_to(folder).as_posix() for p in path.rglob("*") if not p.is_dir()]
    return sorted(found)


def remove_owned(folder: Path, manifest: dict) -> None:
    """Delete what `manifest` says its command wrote in `folder`, and nothing else: the files it
    listed once finished (an unfinished output's entries whole), then folders left empty."""
    entries = manifest.get("entries", [])
    if not manifest.get("complete"):
        for path in _present(folder, entries):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            elif path.exists() or path.is_symlink():
                path.unlink()
        return
    for name in manifest.get("files", []):
        path = folder / name
        if (path.is_file() or path.is_symlink()) and path.parent.resolve().is_relative_to(
            folder.resolve()
        ):
            path.unlink()
    for root in _present(folder, entries):
        if root.is_dir() and not root.is_symlink():
            for sub in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
                if sub.is_dir() and not any(sub.iterdir()):
                    sub.rmdir()
            if not any(root.iterdir()):
                root.rmdir()


def _move_into(source: Path, target: Path) -> None:
    """Rename `source` to `target`; a folder onto a folder that still holds a user's files
    (kept by `remove_owned`) is merged into it file by file."""
    if source.is_dir() and target.is_dir():
        for child in sorted(source.iterdir()):
            _move_into(child, target / child.name)
        source.rmdir()
    else:
        os.replace(source, target)


def take_lock(path: Path, what: Path) -> IO[bytes]:
    """An flock on `path` (released when the file is closed or the process dies), holding this
    process's PID and command; a second writer is refused naming the first."""
    lock = open(path, "a+b")  # noqa: SIM115 (held beyond this function)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read(2000).decode(errors="replace").strip().split("\n", 1)
        lock.close()
        pid = holder[0] or "another process"
        doing = f" (`{holder[1]}`)" if holder[1:] else ""
        raise OutputError(
            f"{what} is being written by process {pid}{doing}: wait for it to finish, or stop "
            "it and run this command again (or choose another --out)"
        ) from None
    lock.truncate(0)
    lock.write(f"{os.getpid()}\n{command_line()}\n".encode())
    lock.flush()
    return lock


def write_json_atomic(path: Path, value: Any) -> None:
    """`value` as JSON at `path`, through a temporary file renamed into place (fsynced)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(json.dumps(value, indent=2) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def publish_record(record: dict, path: Path | None) -> None:
    """A measurement tool's record: printed, and written to `path` where given (atomically, as
    the JSON committed beside a published figure)."""
    print(json.dumps(record, indent=2))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, record)


class Output:
    """A claimed output folder: locked, its manifest written; `finish` records what it holds."""

    def __init__(self, folder: Path, kind: OutputKind, lock: IO[bytes], manifest: dict):
        self.folder, self.kind, self._lock, self.manifest = folder, kind, lock, manifest
        self._depth = 1
        self._finished = False
        self.nestable = False
        self.replaced: dict | None = None
        self.existed: set[str] | None = None  # what a new or empty folder held before us
        self.was_dir = True

    def finish(self, **extra: Any) -> None:
        """Mark the output complete, listing every file under its entries (called again by an
        enclosing claim's finish, it lists what was written since)."""
        self._finished = True
        self.manifest.update(extra, complete=True, finished=time.strftime("%Y-%m-%dT%H:%M:%S"))
        foreign = set(self.manifest.get("foreign", []))
        files = _files(self.folder, self.manifest["entries"])
        self.manifest["files"] = [f for f in files if f not in foreign]
        self.manifest["foreign"] = sorted(foreign.intersection(files))
        write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)

    def install(self, stage: Path) -> None:
        """Move the complete output built in folder `stage` into place: what the earlier output
        wrote is removed first (only that), then each of the stage's entries is renamed in."""
        if self.replaced is not None:
            remove_owned(self.folder, self.replaced)
        self.manifest["entries"] = sorted({*self.manifest["entries"]})
        write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)  # ours, not yet complete
        for path in sorted(stage.iterdir()):
            _move_into(path, self.folder / path.name)
        self.finish()

    def close(self) -> None:
        """Release the claim; the outermost release unlocks the folder."""
        self._depth -= 1
        if self._depth == 0:
            if self._finished:
                self.finish()  # files written after an inner finish are listed too
            if _HELD.get(self.folder.resolve()) is self:
                del _HELD[self.folder.resolve()]
            self._lock.close()
            if not self._finished:
                self._leave_no_trace()

    def _leave_no_trace(self) -> None:
        """A command that failed before writing anything leaves the folder as it found it."""
        if any(p.name not in _ADMIN for p in self.folder.iterdir()) or self.existed is None:
            return
        for name in _ADMIN:
            if name not in self.existed:
                (self.folder / name).unlink(missing_ok=True)
        if not self.was_dir and not any(self.folder.iterdir()):
            self.folder.rmdir()

    def __enter__(self) -> Output:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_HELD: dict[Path, Output] = {}


def claim(
    folder: str | Path,
    kind: OutputKind,
    *,
    overwrite: bool = False,
    nestable: bool = False,
    staged: bool = False,
    **extra: Any,
) -> Output:
    """Check, lock and take `folder` for `kind` (see the module's rule); `extra` goes into the
    manifest. Held `nestable` by this process already, the claim is shared (`overwrite` was the
    holder's to apply). `staged`: the output is built elsewhere and moved in by
    `Output.install`, so an earlier output stays as it was until the new one is complete."""
    folder = Path(folder)
    held = _HELD.get(folder.resolve()) if folder.exists() else None
    if held is not None and held.nestable:
        if held.kind.name != kind.name:
            raise OutputError(f"{folder} is being written as a {held.kind.name} by this command")
        held._depth += 1
        return held
    plan(folder, kind, overwrite=overwrite)  # refuse before writing anything
    was_dir = folder.is_dir()
    existed = {p.name for p in folder.iterdir()} if was_dir else set()
    fresh = not (existed - set(_ADMIN))  # new or empty: a failure before any write undoes us
    folder.mkdir(parents=True, exist_ok=True)
    lock = take_lock(folder / LOCK_NAME, folder)
    try:
        action, earlier = plan(folder, kind, overwrite=overwrite)  # again, now that we hold it
        replaced = earlier if action == "replace" else None
        if replaced is not None and not staged:
            remove_owned(folder, replaced)
            earlier = None
        # Files under our entries that the earlier output did not list are a user's: kept, and
        # never listed as ours (an unfinished earlier output's files are all taken as ours).
        known = set((earlier or {}).get("files", [])) | set((earlier or {}).get("foreign", []))
        entries = sorted({*kind.entries, *(earlier or {}).get("entries", [])})
        present = set(_files(folder, entries)) if earlier and earlier.get("complete") else set()
        manifest = {
            "format": FORMAT,
            "kind": kind.name,
            "command": command_line(),
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "complete": False,
            "entries": entries,
            "files": (earlier or {}).get("files", []),
            "foreign": sorted((present - known) | set((earlier or {}).get("foreign", []))),
            **extra,
        }
        if not staged:
            write_json_atomic(folder / MANIFEST_NAME, manifest)
    except BaseException:
        lock.close()
        raise
    output = Output(folder, kind, lock, manifest)
    output.replaced = replaced if staged else None
    output.existed = existed if fresh else None
    output.was_dir = was_dir
    output.nestable = nestable
    if nestable:
        _HELD[folder.resolve()] = output
    return output


@contextlib.contextmanager
def claimed_file(
    path: Path, what: str, *, overwrite: bool, is_ours: Callable[[Path], bool]
) -> Iterator[Path]:
    """A one-file output at `path`, locked by its sibling `.NAME.lock`: refused where it is a
    folder or a file its writer does not recognise as its own (`is_ours`), or exists without
    `overwrite`. Yields a staging path beside it that replaces `path` only once complete."""
    path = Path(path)

    def check() -> None:
        if path.is_dir():
            raise OutputError(f"{path} is a folder; this writes one file: give --out FILE")
        if path.exists() and not is_ours(path):
            raise OutputError(
                f"{path} is a file marxbot-mj did not write as {what}; refusing to replace it: "
                "choose another --out"
            )
        if path.exists() and not overwrite:
            raise OutputError(
                f"{path} already holds {what}: pass --overwrite to replace it or choose another "
                "--out"
            )

    check()
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = take_lock(path.parent / f".{path.name}.lock", path)
    try:
        check()
        for stale in path.parent.glob(f".{path.name}.partial-*"):
            stale.unlink()  # left by a writer that crashed (the lock says none is running)
        stage = path.parent / f".{path.name}.partial-{os.getpid()}"
        try:
            yield stage
            os.replace(stage, path)
        finally:
            if stage.exists():
                stage.unlink()
    finally:
        lock.close()
