"""The `marxbot-mj` command line: bad input gets a clear error, nothing is overwritten unasked,
and a small generate run writes its dataset and summary."""

import json
import os
import subprocess
import sys

import pytest

from marxbot_cli.main import main
from marxbot_mj.data.dataset import Dataset


def _fails_to_parse(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--runs", "0"], "argument --runs: runs must be a positive integer, got 0"),
        (["--runs", "-3"], "argument --runs: runs must be a positive integer, got -3"),
        (["--runs", "many"], "argument --runs: must be an integer, got 'many'"),
        (["--seed", "-1"], "argument --seed: seed must be a non-negative integer, got -1"),
        (["--wheel-noise", "2"], "argument --wheel-noise: wheel_noise must be a number in [0, 1)"),
        (["--initial-poses", "demo-circle", "--runs", "3"], "demo-circle has 10 poses"),
        (["--station", "square"], "--station: invalid choice: 'square'"),
        (["--task", "fetch"], "--task: invalid choice: 'fetch'"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_generate_refuses_bad_options(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    err = _fails_to_parse(["generate", "--out", str(out), *argv], capsys)
    assert message in err
    assert not out.exists()


def test_generate_refuses_a_folder_holding_something_else(tmp_path, capsys):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["generate", "--runs", "2", "--out", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("marxbot-mj generate: error:") and "Traceback" not in err
    assert "--out" in err
    assert (out / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_generate_writes_a_dataset_and_its_summary(tmp_path, capsys):
    out = tmp_path / "data"

    def generate(seed, *extra):
        return main(
            [*f"generate --runs 4 --seed {seed} --no-figures --out".split(), str(out), *extra]
        )

    assert generate(3) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4 and f"4 runs, {summary['samples']} samples" in printed
    for key in ("reached_fraction", "wall_seconds", "control_steps_per_s"):
        assert key in summary
    assert set(summary["steps_to_goal"]) >= {"median", "max"}
    dataset = Dataset.open(out)
    assert dataset.complete and dataset.num_runs == 4

    # another config into the same folder: refused, the dataset kept; --overwrite replaces it
    before = (out / "summary.json").read_bytes()
    assert generate(4) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "summary.json").read_bytes() == before
    assert generate(4, "--overwrite") == 0
    assert json.loads((out / "summary.json").read_text())["runs"] == 4


def test_the_command_line_needs_no_display():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    result = subprocess.run(
        [sys.executable, "-m", "marxbot_cli", "bench", "generate", "--help"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "--repeat" in result.stdout
    assert "GLFW" not in result.stderr and "DISPLAY" not in result.stderr


def _command_parser(command: list[str]):
    import argparse

    from marxbot_cli.main import build_parser

    parser = build_parser(command)  # a field without help text raises TypeError here
    for word in command:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return parser


def test_every_option_of_every_command_has_help_and_a_shown_default(capsys):
    from marxbot_cli.bench import BENCHES
    from marxbot_cli.main import COMMANDS

    commands = [[name] for name in COMMANDS if name != "bench"] + [["bench", b] for b in BENCHES]
    for command in commands:
        parser = _command_parser(command)
        formatter = parser._get_formatter()
        for action in parser._actions:
            if action.dest == "help":
                continue
            assert action.help, (command, action.dest)
            if not action.required and action.default is not None:
                assert "(default:" in formatter._get_help_string(action), (command, action.dest)


_NO_TORCH = """
import sys
sys.modules["torch"] = None  # `import torch` now raises ImportError, as if it were not installed
from marxbot_cli.main import main
code = main(sys.argv[1:])
assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None], "torch imported"
sys.exit(code)
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["generate", "--runs", "3", "--no-figures", "--out", "{tmp}/data"],
        ["bench", "generate", "--runs", "4", "--repeat", "1"],
        ["bench", "physics", "--seconds", "0.05"],
        ["view", "{tmp}/nothing.rrd"],
        ["train", "--help"],
        ["evaluate", "--help"],
        ["experiment", "--help"],
    ],
)
def test_simulation_commands_run_without_torch(argv, tmp_path):
    argv = [a.format(tmp=tmp_path) for a in argv]
    result = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, *argv], capture_output=True, text=True, timeout=300
    )
    if argv[0] == "view":  # no such file: a clear one-line error, not an ImportError
        assert result.returncode == 2 and "view: error:" in result.stderr
    else:
        assert result.returncode == 0, result.stderr
    assert "ImportError" not in result.stderr and "torch" not in result.stderr


def test_the_library_prints_no_display_warning():
    """The README's Python snippet, where there is no display and no MUJOCO_GL."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    snippet = (
        "import marxbot_mj\n"
        "env = marxbot_mj.load('fixed_goal', station='poly', seed=0)\n"
        "timestep = env.reset()\n"
        "for _ in range(3):\n"
        "    timestep = env.step(env.task.expert_action(env.physics))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", snippet], env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "GLFW" not in result.stderr and "DISPLAY" not in result.stderr, result.stderr


def _fails_in_one_line(argv, capsys, code=1) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    lines = [part for line in err.splitlines() for part in line.split("\r")]
    errors = [line for line in lines if line.startswith(f"marxbot-mj {argv[0]}: error: ")]
    assert "Traceback" not in err and len(errors) == 1, err
    assert lines[-1] == errors[0]  # the last thing said (progress bars closed before it)
    return errors[0]


def test_an_out_that_is_a_file_is_one_clear_line(tmp_path, capsys):
    file = tmp_path / "a_file"
    file.write_text("mine")
    argv = ["generate", "--runs", "2", "--no-figures", "--out", str(file)]
    err = _fails_in_one_line(argv, capsys, code=2)
    assert str(file) in err and "is a file, not a folder" in err
    assert file.read_text() == "mine"


@pytest.mark.parametrize(
    ("error", "words"),
    [
        (OSError(28, "No space left on device", "/data/x"), "No space left on device"),
        (PermissionError(13, "Permission denied", "/data/x"), "choose a folder you may write to"),
        (OSError(30, "Read-only file system", "/data/x"), "the disk is read-only"),
        (MemoryError(), "out of memory"),
    ],
)
def test_os_failures_end_in_one_line_naming_path_and_cause(
    tmp_path, capsys, monkeypatch, error, words
):
    import marxbot_mj.runner.generate as gen

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(gen, "generate", fail)
    err = _fails_in_one_line(["generate", "--runs", "2", "--out", str(tmp_path / "d")], capsys)
    assert words in err
    if isinstance(error, OSError):
        assert "/data/x" in err


def test_a_full_disk_mid_run_keeps_what_was_committed(tmp_path, capsys, monkeypatch):
    import errno

    import marxbot_mj.runner.generate as gen
    from marxbot_mj.data.writer import DatasetWriter

    monkeypatch.setattr(gen, "MIN_BLOCK_RUNS", 2)
    append, calls = DatasetWriter.append, []

    def append_until_full(self, steps, runs):
        calls.append(1)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.folder))
        return append(self, steps, runs)

    monkeypatch.setattr(DatasetWriter, "append", append_until_full)
    out = tmp_path / "d"
    argv = ["generate", "--runs", "12", "--no-figures", "--threads", "1", "--out", str(out)]
    assert "No space left" in _fails_in_one_line(argv, capsys)
    kept = Dataset.open(out)
    assert 2 <= kept.num_runs < 12 and not kept.complete
    monkeypatch.setattr(DatasetWriter, "append", append)
    assert main(argv) == 0 and Dataset.open(out).num_runs == 12  # resumes


def test_check_reports_an_intact_dataset_and_names_a_missing_chunk(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["generate", "--runs", "3", "--no-figures", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert "intact" in capsys.readouterr().out
    (out / "dataset.zarr" / "data" / "scan_colour" / "c" / "0" / "0" / "0").unlink()
    assert main(["check", str(out), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert any(
        "data/scan_colour chunk c/0/0/0: chunk file missing" in p for p in report["problems"]
    )


def test_another_config_in_the_folder_names_the_field_that_differs(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["generate", "--runs", "2", "--no-figures", "--out", str(out)]) == 0
    assert (
        main(["generate", "--runs", "2", "--no-figures", "--station", "poly", "--out", str(out)])
        == 2
    )
    assert "(station 'mono' there, 'poly' asked)" in capsys.readouterr().err


def test_generate_takes_a_goal_and_refuses_one_outside_the_ring(tmp_path, capsys):
    out = tmp_path / "g"
    argv = ["generate", "--task", "ring_goal", "--runs", "2", "--no-figures", "--out", str(out)]
    assert main([*argv, "--goal", "0.7", "0.2", "1.5"]) == 0
    assert Dataset.open(out).config["goal"] == [0.7, 0.2, 1.5]
    with pytest.raises(SystemExit):
        main([*argv, "--goal", "3", "0", "0", "--overwrite"])
    assert "outside Task 2's ring" in capsys.readouterr().err


def test_the_web_viewer_listens_on_this_machine_only_unless_told(tmp_path, capsys):
    from marxbot_cli.simulation import ViewCommand, viewer_command

    files = [tmp_path / "a.rrd"]
    command = viewer_command(files, ViewCommand(path=tmp_path), web=True)
    assert command[command.index("--bind") + 1] == "127.0.0.1"
    assert command[command.index("--web-viewer-port") + 1] == "9090"
    assert command[command.index("--port") + 1] == "9876"
    open_to_all = ViewCommand(path=tmp_path, bind="0.0.0.0", port=8080, grpc_port=8081)
    command = viewer_command(files, open_to_all, web=True)
    assert command[command.index("--bind") + 1] == "0.0.0.0" and "8080" in command
    with pytest.raises(SystemExit):
        main(["view", "--help"])
    assert "ssh -L" in capsys.readouterr().out


def test_more_threads_than_cores_are_capped_with_a_message(capsys):
    from marxbot_cli.simulation import thread_count

    cores = os.cpu_count()
    assert thread_count(1000) == cores
    assert f"this machine has {cores} cores" in capsys.readouterr().err
    assert thread_count(0) == 0 and thread_count(1) == 1
