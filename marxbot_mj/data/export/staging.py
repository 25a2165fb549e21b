"""Where an export is written: a hidden sibling of `--out`, moved into place once complete, under
the output rule of `data.output` (checked, locked, only our files replaced).

A crash or Ctrl-C leaves `--out` as it was (absent, or the previous export) and at most a
`.NAME.partial-PID` sibling, which the next export to the same `--out` removes. A folder export
replaces only the files an earlier export listed in its manifest (a user's file there stays);
a one-file export replaces only a file its writer recognises as its own export.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from marxbot_mj.data.output import OutputKind, claim, claimed_file, plan


@contextlib.contextmanager
def staged_folder(out: Path, kind: OutputKind, *, overwrite: bool) -> Iterator[Path]:
    """Yield a fresh staging folder; on success its entries replace what an earlier export of
    `kind` wrote in `out`."""
    plan(out, kind, overwrite=overwrite)  # refused before anything is written
    with claim(out, kind, overwrite=overwrite, staged=True) as output:
        for stale in out.parent.glob(f".{out.name}.partial-*"):
            shutil.rmtree(stale, ignore_errors=True)  # left by an export that crashed
        stage = out.parent / f".{out.name}.partial-{os.getpid()}"
        stage.mkdir()
        try:
            yield stage
            output.install(stage)
        finally:
            if stage.exists():
                shutil.rmtree(stage)


def staged_file(
    out: Path, what: str, *, overwrite: bool, is_ours: Callable[[Path], bool]
) -> contextlib.AbstractContextManager[Path]:
    """Yield a staging file path that replaces `out` once complete (`data.output.claimed_file`)."""
    return claimed_file(out, what, overwrite=overwrite, is_ours=is_ours)
