"""What made a result: the command, the code's commit, the CPU and the date, for the JSON
committed beside every published number."""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path


def cpu_name() -> str:
    """The CPU's model name (the rates differ 2x between this project's two kinds of VM),
    else the architecture."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({platform.machine()})"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict[str, str]:
    """What made a result, for the JSON beside it: the command, the code's commit (with
    '+changes' where the work tree differs from it), the CPU and the date."""
    root = Path(__file__).resolve().parents[2]
    try:
        git = ["git", "-C", str(root)]

        def run(*args: str) -> str:
            done = subprocess.run([*git, *args], capture_output=True, text=True, timeout=10)
            return done.stdout.strip()

        commit = run("rev-parse", "--short", "HEAD")
        dirty = run("status", "--porcelain", "--untracked-files=no")
        commit = (commit + ("+changes" if dirty else "")) or "unknown"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return {"command": command_line(), "commit": commit, "cpu": cpu_name(),
            "date": time.strftime("%Y-%m-%d")}  # fmt: skip


def command_line() -> str:
    """The command that is writing, as a user would type it: `marxbot-mj ...` for the CLI
    (its script or `python -m marxbot_cli`), `python tools/x.py ...` for a script."""
    program = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path("python")
    if program.name in ("marxbot-mj", "__main__.py") or not program.suffix == ".py":
        return shlex.join(["marxbot-mj", *sys.argv[1:]])
    try:
        program = program.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        pass
    return shlex.join(["python", str(program), *sys.argv[1:]])
