"""`marxbot-mj view` as a process: a busy port or a wrong file is refused (exit 2) before
anything is served, and SIGTERM or SIGINT stops the viewer it started with all its children.

No real viewer runs: a fake `rerun` first on PATH (or a replaced `_run_viewer`) stands in for
it. Like rerun's own Python wrapper, the fake runs the "viewer" as a child of its own, so a
signal to the wrapper alone would leave that grandchild running.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from marxbot_cli import simulation
from marxbot_cli.main import main

pytestmark = pytest.mark.skipif(not hasattr(os, "killpg"), reason="POSIX process groups")

FAKE_RERUN = """\
#!{python}
import os, signal, subprocess, sys, time
if os.environ.get("FAKE_RERUN_STUBBORN"):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # only SIGKILL stops it
if "FAKE_RERUN_EXIT" in os.environ:
    sys.exit(int(os.environ["FAKE_RERUN_EXIT"]))
viewer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
pids = os.environ["FAKE_RERUN_PIDS"]
with open(pids + ".tmp", "w") as f:
    f.write(f"{{os.getpid()}} {{viewer.pid}}")
os.replace(pids + ".tmp", pids)
time.sleep(600)
"""

# `python -m marxbot_cli`, with a shorter wait between SIGTERM and SIGKILL
MAIN_WITH_SHORT_GRACE = """
import sys
from marxbot_cli import simulation
simulation.STOP_GRACE_S = 0.5
from marxbot_cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A real, small .rrd recording."""
    import rerun as rr

    path = tmp_path_factory.mktemp("rrd") / "run_000.rrd"
    stream = rr.RecordingStream("test_view_process")
    stream.save(path)
    stream.log("points", rr.Points3D([[0.0, 0.0, 0.0]]))
    stream.flush()
    stream.disconnect()
    assert path.read_bytes().startswith(b"RRF")
    return path


@pytest.fixture
def fake_rerun(tmp_path) -> dict[str, str]:
    """The environment of a `view` process that finds the fake `rerun` first on PATH."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    script = bin_dir / "rerun"
    script.write_text(FAKE_RERUN.format(python=sys.executable))
    script.chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    env["FAKE_RERUN_PIDS"] = str(tmp_path / "pids")
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def _alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie waiting for its parent to reap it does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    except OSError:  # no /proc: trust kill(pid, 0)
        return True
    return state != "Z"


def _gone(pids: list[int], within_s: float = 5.0) -> bool:
    deadline = time.monotonic() + within_s
    while any(_alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _start_view(argv: list[str], env: dict[str, str], log: Path) -> tuple[subprocess.Popen, list]:
    """A `view` process and the PIDs of the fake wrapper and its viewer, once both run."""
    with log.open("w") as stderr:
        view = subprocess.Popen(argv, env=env, stderr=stderr, start_new_session=True)
    pids_file = Path(env["FAKE_RERUN_PIDS"])
    deadline = time.monotonic() + 60
    while not pids_file.exists():
        if view.poll() is not None or time.monotonic() > deadline:
            view.kill()
            pytest.fail(f"the fake viewer never started: {log.read_text()}")
        time.sleep(0.05)
    return view, [int(p) for p in pids_file.read_text().split()]


def _kill_group(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.killpg(os.getpgid(pid), signal.SIGKILL)
        except ProcessLookupError:
            pass


# (a) a busy port ------------------------------------------------------------------------------


@pytest.fixture
def viewer_runs(monkeypatch) -> list[list[str]]:
    """The viewer command lines `view` would have run (none runs)."""
    runs: list[list[str]] = []
    monkeypatch.setattr(simulation, "_run_viewer", lambda argv: runs.append(argv) or 0)
    return runs


@pytest.mark.parametrize("flag", ["--port", "--grpc-port"])
@pytest.mark.parametrize("listen_on", ["127.0.0.1", "0.0.0.0"])
def test_a_busy_port_is_refused_before_anything_is_served(
    flag, listen_on, recording, viewer_runs, capsys
):
    port, grpc_port = _free_ports(2)
    argv = ["view", str(recording), "--web", "--port", str(port), "--grpc-port", str(grpc_port)]
    # the positive control: both ports free, the check is passed and the viewer started
    assert main(argv) == 0 and len(viewer_runs) == 1
    assert "serving rerun's web viewer at http://127.0.0.1:" in capsys.readouterr().err

    busy = port if flag == "--port" else grpc_port
    with socket.socket() as other_viewer:
        other_viewer.bind((listen_on, busy))
        other_viewer.listen()
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == (
        f"marxbot-mj view: error: port {busy} on 127.0.0.1 is in use (another viewer?): "
        f"stop it or pass {flag} N\n"
    )
    assert "serving" not in err and len(viewer_runs) == 1


def test_a_port_a_stopped_viewer_left_in_time_wait_is_not_refused(recording, viewer_runs):
    """The probe binds as rerun does (SO_REUSEADDR on): right after a viewer is stopped, the
    port its connections left in TIME_WAIT is free to it and must not be refused."""
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    connection, _ = server.accept()
    connection.close()  # the server closes first: its end waits in TIME_WAIT
    server.close()
    client.recv(1)
    client.close()
    # the control: the port is in TIME_WAIT, a bind without SO_REUSEADDR fails
    with socket.socket() as strict, pytest.raises(OSError):
        strict.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        strict.bind(("127.0.0.1", port))
    (grpc_port,) = _free_ports(1)
    argv = ["view", str(recording), "--web", "--port", str(port), "--grpc-port", str(grpc_port)]
    assert main(argv) == 0 and len(viewer_runs) == 1


@pytest.mark.parametrize(
    "ports, why",
    [
        (["--port", "0"], "port must be a TCP port"),
        (["--grpc-port", "70000"], "grpc_port must be a TCP port"),
        (["--port", "9000", "--grpc-port", "9000"], "must differ"),
    ],
)
def test_ports_that_cannot_be_served_are_refused(ports, why, recording, viewer_runs, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["view", str(recording), "--web", *ports])
    assert exit_.value.code == 2 and why in capsys.readouterr().err and not viewer_runs


# (b) SIGTERM and SIGINT stop the viewer -------------------------------------------------------


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_to_view_stops_the_viewer_and_its_children(
    signum, code, recording, fake_rerun, tmp_path
):
    port, grpc_port = _free_ports(2)
    argv = [sys.executable, "-m", "marxbot_cli", "view", str(recording), "--web"]
    argv += ["--port", str(port), "--grpc-port", str(grpc_port)]
    view, pids = _start_view(argv, fake_rerun, tmp_path / "stderr")
    try:
        time.sleep(0.2)
        assert all(_alive(p) for p in pids), "the control: wrapper and viewer run"
        os.kill(view.pid, signum)
        assert view.wait(timeout=30) == code
        assert _gone(pids), f"left running: {[p for p in pids if _alive(p)]}"
    finally:
        view.kill()
        _kill_group(pids)
    assert "serving rerun's web viewer" in (tmp_path / "stderr").read_text()


def test_a_viewer_that_ignores_sigterm_is_killed_after_the_grace(recording, fake_rerun, tmp_path):
    port, grpc_port = _free_ports(2)
    argv = [sys.executable, "-c", MAIN_WITH_SHORT_GRACE, "view", str(recording), "--web"]
    argv += ["--port", str(port), "--grpc-port", str(grpc_port)]
    view, pids = _start_view(argv, dict(fake_rerun, FAKE_RERUN_STUBBORN="1"), tmp_path / "err")
    try:
        os.kill(view.pid, signal.SIGTERM)
        time.sleep(0.2)
        assert _alive(pids[0]), "the control: the wrapper ignores SIGTERM"
        assert view.wait(timeout=30) == 143
        assert _gone(pids), f"left running: {[p for p in pids if _alive(p)]}"
    finally:
        view.kill()
        _kill_group(pids)


def test_a_signal_to_the_wrapper_alone_leaves_its_viewer_running(fake_rerun, tmp_path):
    """Why `view` signals the whole process group: the wrapper's own child outlives it."""
    found = shutil.which("rerun", path=fake_rerun["PATH"])
    assert found == str(tmp_path / "bin" / "rerun")  # the fake, not the real one
    fake = subprocess.Popen([found], env=fake_rerun)
    pids_file = Path(fake_rerun["FAKE_RERUN_PIDS"])
    deadline = time.monotonic() + 30
    while not pids_file.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = [int(p) for p in pids_file.read_text().split()]
    try:
        fake.terminate()
        assert fake.wait(timeout=10) == -signal.SIGTERM
        time.sleep(0.2)
        assert _alive(pids[1])
    finally:
        os.kill(pids[1], signal.SIGKILL)


def test_the_viewers_own_exit_code_is_passed_on(recording, fake_rerun, tmp_path):
    port, grpc_port = _free_ports(2)
    argv = [sys.executable, "-m", "marxbot_cli", "view", str(recording), "--web"]
    argv += ["--port", str(port), "--grpc-port", str(grpc_port)]
    result = subprocess.run(
        argv, env=dict(fake_rerun, FAKE_RERUN_EXIT="3"), capture_output=True, timeout=60
    )
    assert result.returncode == 3


# (c) a wrong file -----------------------------------------------------------------------------


def _wrong(kind: str, tmp_path: Path) -> Path:
    if kind == "missing":
        return tmp_path / "nothing.rrd"
    if kind == "other suffix":
        path = tmp_path / "notes.txt"
    elif kind == "not a recording":
        path = tmp_path / "fake.rrd"
    elif kind == "empty folder":
        (tmp_path / "empty").mkdir()
        return tmp_path / "empty"
    else:  # a folder with one recording and one file that only has the name
        folder = tmp_path / "mixed"
        folder.mkdir()
        path = folder / "b_fake.rrd"
    path.write_text("not a recording\n")
    return path.parent if kind == "folder with a fake" else path


@pytest.mark.parametrize(
    "kind", ["missing", "other suffix", "not a recording", "empty folder", "folder with a fake"]
)
def test_a_wrong_file_is_refused_with_exit_2(kind, recording, tmp_path, viewer_runs, capsys):
    # the positive control: the real recording, alone or in a folder, is opened
    assert main(["view", str(recording), "--web"] + _ports()) == 0
    assert main(["view", str(recording.parent), "--web"] + _ports()) == 0
    assert len(viewer_runs) == 2 and viewer_runs[1][-1] == str(recording)
    capsys.readouterr()

    path = _wrong(kind, tmp_path)
    if kind == "folder with a fake":
        (path / "a_real.rrd").write_bytes(recording.read_bytes())
    assert main(["view", str(path), "--web"] + _ports()) == 2
    err = capsys.readouterr().err
    assert err.startswith("marxbot-mj view: error: ") and "is not a .rrd recording" in err
    assert err.count("\n") == 1 and "serving" not in err and len(viewer_runs) == 2


def test_a_wrong_file_exits_2_from_the_command_line(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "marxbot_cli", "view", str(tmp_path / "nothing.rrd")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert "is not a .rrd recording" in result.stderr and "Traceback" not in result.stderr


def _ports() -> list[str]:
    port, grpc_port = _free_ports(2)
    return ["--port", str(port), "--grpc-port", str(grpc_port)]
