"""The `marxbot-mj` command line: bad input gets a clear error, nothing is overwritten unasked,
and a small generate run writes its dataset and summary."""

import json
import os
import subprocess
import sys

import pytest

from marxbot_mj.dataset import Dataset
from training.cli import main


def _fails_to_parse(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--runs", "0"], "--runs: must be a positive integer, got 0"),
        (["--runs", "-3"], "--runs: must be a positive integer, got -3"),
        (["--runs", "many"], "--runs: must be a positive integer, got 'many'"),
        (["--seed", "-1"], "--seed: must be >= 0, got -1"),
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
        [sys.executable, "-m", "training.cli", "bench", "generate", "--help"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "--repeat" in result.stdout
    assert "GLFW" not in result.stderr and "DISPLAY" not in result.stderr
