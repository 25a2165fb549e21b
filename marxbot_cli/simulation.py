"""The simulation commands, which need no torch: `generate`, `check` and `view`."""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.backend import Simulator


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

    def __post_init__(self) -> None:
        for name, port in (("port", self.port), ("grpc_port", self.grpc_port)):
            if not 1 <= port <= 65535:
                raise ValueError(f"{name} must be a TCP port, 1 to 65535, got {port}")
        if self.port == self.grpc_port:
            raise ValueError(f"port and grpc_port must differ, both are {self.port}")


def add(name: str, parser: argparse.ArgumentParser) -> None:
    if name == "generate":
        add_options(parser, GenerateConfig)
        add_options(parser, GenerateCommand)
        add_options(parser, Simulator)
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
    from marxbot_mj.data.output import claim
    from marxbot_mj.data.writer import DATASET_OUTPUT

    config = build_or_exit(parser, GenerateConfig, args)
    command = build_or_exit(parser, GenerateCommand, args)
    simulator = build_or_exit(parser, Simulator, args)
    if command.ray and simulator != Simulator():
        parser.error(
            "--ray simulates its shards on the mujoco backend: drop --backend/--backend-device"
        )
    # Held through the figures and recordings too; the dataset writer shares the claim.
    with claim(command.out, DATASET_OUTPUT, overwrite=command.overwrite, nestable=True) as output:
        summary = _simulate(config, command, simulator)
        if command.figures:
            from marxbot_mj.plots import plot_dataset

            summary["figures"] = [str(p) for p in plot_dataset(command.out)]
        if command.rerun:
            from marxbot_mj.recording import record_dataset

            summary["recordings"] = [str(p) for p in record_dataset(command.out)]
        output.finish()
    _print_summary(summary)
    return 0


def _simulate(config: GenerateConfig, command: GenerateCommand, simulator: Simulator) -> dict:
    from marxbot_mj.runner.generate import generate

    if command.ray:
        from marxbot_mj.runner.scale import generate_on_ray

        return generate_on_ray(
            config, command.out, address=command.ray, threads=command.threads or 1,
            overwrite=command.overwrite,
        )  # fmt: skip
    return generate(
        config, command.out, threads=thread_count(command.threads), overwrite=command.overwrite,
        simulator=simulator,
    )  # fmt: skip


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


RRD_MAGIC = b"RRF"  # how every rerun recording starts (RRF2 for rerun 0.41's)
STOP_GRACE_S = 5.0  # how long the viewer has to stop after SIGTERM before it is killed


def _recordings(path: Path) -> list[Path]:
    """The .rrd recordings `path` names (a file, or a folder of them); a `ValueError` (exit 2)
    saying why where it names none."""
    refused = f"{path} is not a .rrd recording (or a folder holding some)"
    if path.is_dir():
        files = sorted(f for f in path.glob("**/*.rrd") if f.is_file())
        if not files:
            raise ValueError(f"{refused}: the folder holds no .rrd file")
    elif not path.exists():
        raise ValueError(f"{refused}: there is no such file or folder")
    elif path.suffix != ".rrd":
        raise ValueError(f"{refused}: its name does not end in .rrd")
    else:
        files = [path]
    for f in files:
        with f.open("rb") as stream:
            if stream.read(len(RRD_MAGIC)) != RRD_MAGIC:
                raise ValueError(
                    f"{f} is not a .rrd recording: it does not start as rerun's recordings do"
                )
    return files


def _refuse_a_busy_port(bind: str, port: int, flag: str) -> None:
    """A `ValueError` (exit 2) where the viewer could not listen on `port` of `bind`.

    The probe binds as rerun's own listeners do (Rust sets SO_REUSEADDR on Unix): a port some
    process listens on is refused, one that a viewer just stopped left in TIME_WAIT is not."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(
            bind, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )[0]
    except socket.gaierror as error:
        raise ValueError(f"--bind {bind}: not an address of this machine ({error})") from None
    with socket.socket(family, kind, proto) as probe:
        if os.name == "posix":  # elsewhere (Windows) SO_REUSEADDR would share a busy port
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as error:
            if error.errno == errno.EADDRINUSE:
                raise ValueError(
                    f"port {port} on {bind} is in use (another viewer?): stop it or pass {flag} N"
                ) from None
            raise ValueError(
                f"cannot listen on port {port} of {bind}: {error.strerror or error} "
                f"(pass {flag} N, or another --bind)"
            ) from None


class _Stop(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop_viewer(child: subprocess.Popen) -> None:
    """Stop `child` and every process of its group: SIGTERM, `STOP_GRACE_S` seconds, SIGKILL;
    the child is reaped."""
    if not hasattr(os, "killpg"):  # no process groups (Windows)
        child.terminate()
        try:
            child.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.pid, signal.SIGTERM)
    try:
        child.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        pass
    # whatever is left of the group (rerun's Python wrapper runs the viewer as its own child)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.pid, signal.SIGKILL)
    child.wait()


def _run_viewer(argv: list[str]) -> int:
    """Run the viewer `argv` in a process group of its own; SIGINT or SIGTERM to this process
    stops that group (see `_stop_viewer`) and returns 128 + the signal's number."""
    if threading.current_thread() is not threading.main_thread():  # no signal handlers there
        child = subprocess.Popen(argv, start_new_session=True)
        try:
            return child.wait()
        finally:
            if child.poll() is None:
                _stop_viewer(child)
    received: list[int] = []
    armed = False  # raise from the handler only while waiting for the child, and only once

    def on_signal(signum: int, frame: object) -> None:
        nonlocal armed
        received.append(signum)
        if armed:
            armed = False
            raise _Stop(signum)

    stopping = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, on_signal) for s in stopping}
    child = None
    try:
        child = subprocess.Popen(argv, start_new_session=True)
        armed = True
        if received:  # a signal came while the child was being started
            armed = False
            raise _Stop(received[0])
        code = child.wait()
        armed = False
        return 128 - code if code < 0 else code  # killed by a signal: the shell's convention
    except _Stop as stop:
        armed = False
        if child is not None:
            _stop_viewer(child)
        name = "interrupted" if stop.signum == signal.SIGINT else "terminated"
        print(f"{name}: the viewer is stopped", file=sys.stderr)
        return 128 + stop.signum
    finally:
        armed = False
        if child is not None and child.poll() is None:  # another exception
            _stop_viewer(child)
        for s, handler in previous.items():
            signal.signal(s, handler)


def _view(command: ViewCommand) -> int:
    """Open the recordings `command.path` names in rerun's viewer, its web viewer where asked
    or where there is no display, and wait until it ends.

    Exit code: the viewer's own; 2 for a refused input (no .rrd recording there, a port some
    process listens on), before anything is served; 130 after SIGINT (Ctrl-C) and 143 after
    SIGTERM, once the viewer and every process of its group are stopped (`_stop_viewer`)."""
    files = _recordings(command.path)
    web = command.web or not has_display()
    if web:
        _refuse_a_busy_port(command.bind, command.port, "--port")
        _refuse_a_busy_port(command.bind, command.grpc_port, "--grpc-port")
        print(
            f"serving rerun's web viewer at http://{command.bind}:{command.port} "
            f"(gRPC on port {command.grpc_port}); from another machine, tunnel both ports: "
            f"ssh -L {command.port}:localhost:{command.port} "
            f"-L {command.grpc_port}:localhost:{command.grpc_port} HOST, then browse to "
            f"http://localhost:{command.port}. Ctrl-C stops it.",
            file=sys.stderr,
        )
    return _run_viewer(viewer_command(files, command, web))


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
