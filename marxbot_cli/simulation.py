"""The simulation commands, which need no torch: `generate`, `check` and `view`."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit
from marxbot_mj.episode.runs import GenerateConfig


def thread_count(threads: int) -> int:
    """`threads` (0: all cores), capped at the cores there are: more only contend."""
    cores = os.cpu_count() or 1
    if threads > cores:
        print(
            f"--threads {threads}: this machine has {cores} cores; using {cores}", file=sys.stderr
        )
        return cores
    return threads


RAY_HELP = (
    "run on a Ray cluster: local (start one here; local:N with N CPUs), auto (the cluster this "
    "machine belongs to), HOST:PORT or ray://HOST:10001; needs the ray extra (docs/SCALE.md)"
)


@dataclass(frozen=True)
class GenerateCommand:
    out: Path = field(metadata={"help": "dataset folder (a partial one is resumed)"})
    threads: int = field(
        default=0,
        metadata={"help": "simulation threads; 0: all cores (with --ray: per task, 0: 1)"},
    )
    overwrite: bool = field(
        default=False, metadata={"help": "replace a dataset made with another config"}
    )
    rerun: bool = field(
        default=False, metadata={"help": "also write rerun recordings of some runs"}
    )
    figures: bool = field(default=True, metadata={"help": "draw the dataset's figures (PNG)"})
    ray: str | None = field(default=None, metadata={"help": RAY_HELP})

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0: all cores), got {self.threads}")


@dataclass(frozen=True)
class ViewCommand:
    path: Path = field(metadata={"help": "a .rrd file, or a folder of them", "positional": True})
    web: bool = field(
        default=False,
        metadata={"help": "serve the web viewer even where there is a display (without one, "
                  "it is served anyway)"},
    )  # fmt: skip
    bind: str = field(
        default="127.0.0.1",
        metadata={"help": "address the web viewer listens on; 0.0.0.0 exposes it to the "
                  "network (prefer an SSH tunnel: ssh -L PORT:localhost:PORT -L "
                  "GRPC_PORT:localhost:GRPC_PORT HOST)"},
    )  # fmt: skip
    port: int = field(default=9090, metadata={"help": "HTTP port of the web viewer"})
    grpc_port: int = field(
        default=9876, metadata={"help": "port of the gRPC server the web viewer reads from"}
    )


def add(name: str, parser: argparse.ArgumentParser) -> None:
    if name == "generate":
        add_options(parser, GenerateConfig)
        add_options(parser, GenerateCommand)
        parser.set_defaults(run=lambda args: _generate(parser, args))
    elif name == "check":
        add_options(parser, CheckCommand)
        parser.set_defaults(run=lambda args: _check(build_or_exit(parser, CheckCommand, args)))
    else:
        parser.description += (
            ". Without a display it serves rerun's web viewer on this machine only "
            "(127.0.0.1); to open it from another machine, tunnel both ports over SSH "
            "(see --bind) and browse to http://localhost:PORT."
        )
        add_options(parser, ViewCommand)
        parser.set_defaults(run=lambda args: _view(build_or_exit(parser, ViewCommand, args)))


def _generate(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from marxbot_mj.runner.generate import generate

    config = build_or_exit(parser, GenerateConfig, args)
    command = build_or_exit(parser, GenerateCommand, args)
    if command.ray:
        from marxbot_mj.runner.scale import generate_on_ray

        summary = generate_on_ray(
            config,
            command.out,
            address=command.ray,
            threads=command.threads or 1,
            overwrite=command.overwrite,
        )
    else:
        summary = generate(
            config, command.out, threads=thread_count(command.threads), overwrite=command.overwrite
        )
    if command.figures:
        from marxbot_mj.plots import plot_dataset

        summary["figures"] = [str(p) for p in plot_dataset(command.out)]
    if command.rerun:
        from marxbot_mj.recording import record_dataset

        summary["recordings"] = [str(p) for p in record_dataset(command.out)]
    _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    steps = summary["steps_to_goal"]
    rate = summary["control_steps_per_s"]
    speed = f"{rate:,.0f} control steps/s" if rate else "nothing left to simulate"
    print(
        f"{summary['runs']} runs, {summary['samples']} samples; "
        f"reached {summary['reached_fraction']:.2%}"
        f"; steps to goal median {steps['median']}, max {steps['max']}; touched the station "
        f"{summary['station_contact_fraction']:.2%}; {summary['wall_seconds']} s ({speed})"
    )
    missed = summary["runs"] - round(summary["reached_fraction"] * summary["runs"])
    if missed:
        listed = ", ".join(map(str, summary["unreached_runs"]))
        more = ", ..." if missed > len(summary["unreached_runs"]) else ""
        print(f"the goal was not reached in {missed} runs: {listed}{more}")
    for key in ("figures", "recordings"):
        if summary.get(key):
            print(f"{key}: {Path(summary[key][0]).parent}/ ({len(summary[key])} files)")


def has_display() -> bool:
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(files: list[Path], command: ViewCommand, web: bool) -> list[str]:
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not web:
        return [rerun, *map(str, files)]
    ports = ["--bind", command.bind, "--web-viewer-port", str(command.port)]
    return [rerun, "--serve-web", *ports, "--port", str(command.grpc_port), *map(str, files)]


def _view(command: ViewCommand) -> int:
    path = command.path
    files = sorted(path.glob("**/*.rrd")) if path.is_dir() else [path]
    if not files or not all(f.is_file() and f.suffix == ".rrd" for f in files):
        raise FileNotFoundError(f"{path} is not a .rrd recording (or a folder holding some)")
    web = command.web or not has_display()
    if web:
        print(
            f"serving rerun's web viewer at http://{command.bind}:{command.port} "
            f"(gRPC on port {command.grpc_port}); from another machine, tunnel both ports: "
            f"ssh -L {command.port}:localhost:{command.port} "
            f"-L {command.grpc_port}:localhost:{command.grpc_port} HOST, then browse to "
            f"http://localhost:{command.port}. Ctrl-C stops it.",
            file=sys.stderr,
        )
    return subprocess.call(viewer_command(files, command, web))


@dataclass(frozen=True)
class CheckCommand:
    dataset: Path = field(metadata={"help": "a dataset folder", "positional": True})
    json: bool = field(default=False, metadata={"help": "print the report as JSON"})


def _check(command: CheckCommand) -> int:
    import json

    from marxbot_mj.data.dataset import check_dataset

    report = check_dataset(command.dataset)
    print(json.dumps(report.to_dict(), indent=2) if command.json else report.format())
    return 0 if report.ok else 1
