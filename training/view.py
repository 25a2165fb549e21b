"""`marxbot-mj view PATH`: open a rerun recording in the rerun viewer."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path


def has_display() -> bool:
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(path: Path, web: bool) -> list[str]:
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    return [rerun, "--serve-web", str(path)] if web else [rerun, str(path)]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open a .rrd recording in the rerun viewer")
    p.add_argument("path", help="a .rrd file, or a folder of them")
    p.add_argument(
        "--web", action="store_true", help="serve the web viewer instead (no display needed)"
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    path = Path(args.path)
    files = sorted(path.glob("**/*.rrd")) if path.is_dir() else [path]
    if not files or not all(f.is_file() and f.suffix == ".rrd" for f in files):
        raise FileNotFoundError(f"{path} is not a .rrd recording (or a folder holding some)")
    web = args.web or not has_display()
    if web and not args.web:
        print(
            "no display here: serving rerun's web viewer instead; open the URL it prints in a "
            "browser (over ssh, forward the ports first: "
            "ssh -L 9090:localhost:9090 -L 9876:localhost:9876 HOST), "
            "or copy the file to a machine with a display and run `rerun FILE`",
            file=sys.stderr,
        )
    command = viewer_command(files[0], web)[:-1] + [str(f) for f in files]
    return subprocess.call(command)
