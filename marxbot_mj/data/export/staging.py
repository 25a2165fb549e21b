"""Where an export is written: a hidden sibling of `--out`, moved into place once complete.

A crash or Ctrl-C leaves `--out` as it was (absent, or the previous export) and at most a
`.NAME.partial-PID` sibling, which the next export to the same `--out` removes. An existing
`--out` is replaced only with `overwrite`, and only when it is an export of the same format:
a folder or file holding anything else is refused, never deleted.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from marxbot_mj.data.export.config import ExportError


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def check_out(out: Path, *, kind: str, overwrite: bool, is_ours: Callable[[Path], bool]) -> None:
    """Refuse an `out` that exists and may not be replaced, with the fix in the message."""
    if not out.exists():
        return
    if kind == "folder" and not out.is_dir():
        raise ExportError(f"{out} is a file; this format writes a folder: choose another --out")
    if kind == "file" and out.is_dir():
        raise ExportError(f"{out} is a folder; this format writes one file: give --out FILE.hdf5")
    if kind == "folder" and not any(out.iterdir()):
        return  # an empty folder is as good as none
    if not is_ours(out):
        what = "files that are not" if kind == "folder" else "a file that is not"
        raise ExportError(
            f"{out} already holds {what} an export of this format: choose an empty or new --out"
        )
    if not overwrite:
        raise ExportError(f"{out} already holds an export: pass --overwrite to replace it")


@contextlib.contextmanager
def staged(
    out: Path, *, kind: str, overwrite: bool, is_ours: Callable[[Path], bool]
) -> Iterator[Path]:
    """Yield a fresh staging path (a folder for `kind` "folder"); on success it replaces `out`."""
    check_out(out, kind=kind, overwrite=overwrite, is_ours=is_ours)
    out.parent.mkdir(parents=True, exist_ok=True)
    for stale in out.parent.glob(f".{out.name}.partial-*"):
        _remove(stale)  # left by an export that crashed
    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    if kind == "folder":
        stage.mkdir()
    try:
        yield stage
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        if out.exists():
            # Only an empty folder or an export of ours gets here (check_out); keep it until
            # the new one is in place.
            out.rename(old)
        stage.rename(out)
        if old.exists():
            _remove(old)
    finally:
        if stage.exists():
            _remove(stage)
