"""`marxbot-mj`: the experiment runner's command line.

Only the command asked for is built and imported (its options come from config dataclasses in
modules that import no torch), so `--help` answers at once and the simulation commands
(`generate`, `view`, `bench physics`, `bench generate`) run where torch is not installed.
Every failure ends in one line naming its cause (and the path, for a file-system failure) and
a non-zero exit code; nothing committed is lost.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

from marxbot_cli.options import HelpFormatter

# name: (module in marxbot_cli, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "generate": ("simulation", "roll out the expert into a dataset"),
    "check": ("simulation", "check a dataset: its layout and every block against its checksum"),
    "view": ("simulation", "open .rrd recordings in the rerun viewer"),
    "export": ("export", "write a dataset in the layout LeRobot or robomimic reads"),
    "train": ("learning", "train a network to imitate the expert on a dataset"),
    "evaluate": ("learning", "drive a learned controller in closed loop beside the expert"),
    "dagger": ("learning", "DAgger rounds: the learner drives, the expert labels, all aggregated"),
    "export-policy": ("policy_export", "a trained controller as one ONNX file (onnxruntime)"),
    "release": ("learning", "a trained controller as a small folder with its model card"),
    "experiment": ("learning", "run a preset end to end: datasets, training, evaluation, report"),
    "robustness": ("robustness", "a controller and the expert under each perturbation (a matrix)"),
    "bench": ("bench", "speed benchmarks that print figures"),
}
PROG = "marxbot-mj"


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser, with the options of the command named in `argv` only (the others listed)."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Learning relative interactions through imitation, in MuJoCo.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, text) in COMMANDS.items():
        command = sub.add_parser(name, help=text, description=text, formatter_class=HelpFormatter)
        if name == wanted:
            importlib.import_module(f"marxbot_cli.{module}").add(name, command)
    return parser


def _failure(error: BaseException) -> tuple[str, int]:
    """One line and an exit code for a failure a user can meet."""
    if isinstance(error, MemoryError):
        return "out of memory: ask for fewer runs or a smaller batch, or free memory", 1
    if isinstance(error, OSError):
        where = f"{error.filename}: " if error.filename else ""
        cause = error.strerror or str(error)
        hint = {
            errno.ENOSPC: " (free some disk space; what was committed before is kept)",
            errno.EACCES: " (choose a folder you may write to)",
            errno.EROFS: " (the disk is read-only: choose another --out)",
        }.get(error.errno or 0, "")
        return f"{where}{cause}{hint}", 1
    return str(error), 2


def main(argv: list[str] | None = None) -> int:
    # Nothing here renders: without this, dm_control probes GLFW and warns that DISPLAY is unset.
    os.environ.setdefault("MUJOCO_GL", "disable")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print(
            "\ninterrupted: everything committed so far is kept; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    except (ValueError, OSError, MemoryError) as error:
        message, code = _failure(error)
        print(f"{PROG} {args.command}: error: {message}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
