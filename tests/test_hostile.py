"""A hostile user against every command that writes (docs/RELIABILITY.md): each case runs
through the command line and fails on any data loss, silent acceptance or leftover lock; each
refusal stands beside its positive control (the same command on good input succeeds), so a
refusal for the wrong reason cannot pass. `view`'s processes: tests/test_view_process.py; an
interrupted training resumed: tests/test_train_resume.py."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from marxbot_cli.main import main

REPO = Path(__file__).resolve().parent.parent
MODEL = REPO / "models" / "task1-poly"
EVAL = ["evaluate", "--runs", "2", "--seed", "5", "--no-demos", "--no-figures"]


def cli(capsys, *argv) -> tuple[int, str]:
    """Exit code and output (stderr, then stdout) of `marxbot-mj ARGV`, run in this process."""
    code = main([str(a) for a in argv])
    said = capsys.readouterr()
    return code, said.err + said.out


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` and its bytes."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A small dataset, a 1-epoch training run on it and an evaluation of that run."""
    root = tmp_path_factory.mktemp("hostile")
    data, run, evaluation = root / "data", root / "run", root / "eval"
    assert (
        main(["generate", "--runs", "6", "--no-figures", "--threads", "1", "--out", str(data)]) == 0
    )
    assert main(["train", "--data", str(data), "--out", str(run), "--max-epochs", "1",
                 "--no-progress"]) == 0  # fmt: skip
    assert main([*EVAL, "--model", str(run), "--out", str(evaluation), "--threads", "1"]) == 0
    return {"data": data, "run": run, "eval": evaluation}


# --------------------------------------------------------------------------- no data loss


def test_evaluate_refuses_a_folder_of_the_users_files_before_writing_anything(tmp_path, capsys):
    mine = tmp_path / "mine"
    (mine / "figures").mkdir(parents=True)
    (mine / "metrics.json").write_text("my numbers")
    (mine / "figures" / "mine.png").write_bytes(b"my figure")
    before = snapshot(mine)
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", mine)
    assert code == 2 and "did not write" in err and "metrics.json" in err
    assert snapshot(mine) == before and sorted(os.listdir(mine)) == ["figures", "metrics.json"]
    # A user's file in learned/: refused before expert/ is written.
    other = tmp_path / "other"
    (other / "learned").mkdir(parents=True)
    (other / "learned" / "notes.txt").write_text("mine")
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", other)
    assert code == 2 and sorted(os.listdir(other)) == ["learned"]
    # Positive control: a new folder gets the evaluation.
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", tmp_path / "new")
    assert code == 0, err
    assert (tmp_path / "new" / "metrics.json").exists()


def test_evaluate_into_a_training_run_or_a_release_is_refused(tmp_path, capsys, work):
    release = tmp_path / "release"
    shutil.copytree(MODEL, release)
    for folder in (work["run"], release):
        before = snapshot(folder)
        code, err = cli(capsys, *EVAL, "--model", folder, "--out", folder)
        assert code == 2 and ("did not write" in err or "will not write into it" in err), err
        assert snapshot(folder) == before
    code, err = cli(capsys, *EVAL, "--model", release, "--out", tmp_path / "fresh")
    assert code == 0, err  # positive control: the same model, a new folder


def test_evaluate_again_reuses_and_overwrite_replaces_only_its_own_files(tmp_path, capsys):
    out = tmp_path / "eval"
    assert cli(capsys, *EVAL, "--model", MODEL, "--out", out)[0] == 0
    (out / "NOTES.txt").write_text("mine")
    (out / "figures").mkdir()
    (out / "figures" / "mine.png").write_bytes(b"mine too")
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", out)  # reused
    assert code == 0, err
    code, err = cli(capsys, *EVAL, "--seed", "6", "--model", MODEL, "--out", out, "--overwrite")
    assert code == 0, err
    assert (out / "NOTES.txt").read_text() == "mine"
    assert (out / "figures" / "mine.png").read_bytes() == b"mine too"
    assert json.loads((out / "metrics.json").read_text())["config"]["seed"] == 6
    # A user's file inside a run set's own folder: that run set is refused, the file kept.
    (out / "learned" / "mine.txt").write_text("mine")
    code, err = cli(capsys, *EVAL, "--seed", "7", "--model", MODEL, "--out", out, "--overwrite")
    assert code == 2 and "mine.txt" in err and (out / "learned" / "mine.txt").exists()


def test_export_overwrite_keeps_the_users_files(tmp_path, capsys, work):
    pytest.importorskip("pyarrow")
    out = tmp_path / "lerobot"
    assert cli(capsys, "export", work["data"], "--format", "lerobot", "--out", out)[0] == 0
    (out / "NOTES.txt").write_text("mine")
    (out / "meta" / "mine.txt").write_text("mine too")
    code, err = cli(capsys, "export", work["data"], "--format", "lerobot", "--out", out)
    assert code == 2 and "pass --overwrite" in err
    code, err = cli(
        capsys, "export", work["data"], "--format", "lerobot", "--out", out, "--overwrite"
    )
    assert code == 0, err
    assert (out / "NOTES.txt").read_text() == "mine"
    assert (out / "meta" / "mine.txt").read_text() == "mine too"
    assert (out / "meta" / "info.json").exists()


def test_export_never_replaces_a_users_hdf5_file(tmp_path, capsys, work):
    h5py = pytest.importorskip("h5py")
    mine = tmp_path / "mine.hdf5"
    with h5py.File(mine, "w") as f:
        f.create_group("data").attrs["total"] = 3  # looks like robomimic; not ours
    before = mine.read_bytes()
    for extra in ([], ["--overwrite"]):
        code, err = cli(capsys, "export", work["data"], "--format", "robomimic", "--out", mine,
                        *extra)  # fmt: skip
        assert code == 2 and "did not write" in err and "already holds" not in err, err
    assert mine.read_bytes() == before
    ours = tmp_path / "ours.hdf5"  # positive control: our export is replaced, with --overwrite
    assert cli(capsys, "export", work["data"], "--format", "robomimic", "--out", ours)[0] == 0
    code, err = cli(capsys, "export", work["data"], "--format", "robomimic", "--out", ours)
    assert code == 2 and "pass --overwrite" in err
    assert cli(capsys, "export", work["data"], "--format", "robomimic", "--out", ours,
               "--overwrite")[0] == 0  # fmt: skip


def test_release_replaces_an_earlier_release_only_with_overwrite(tmp_path, capsys, work):
    out = tmp_path / "models" / "mine"
    argv = ["release", "--train", work["run"], "--eval", work["eval"], "--out", out, "--name", "m"]
    assert cli(capsys, *argv)[0] == 0
    (out / "NOTES.txt").write_text("mine")
    before = snapshot(out)
    code, err = cli(capsys, *argv)
    assert code == 2 and "pass --overwrite" in err and snapshot(out) == before
    code, err = cli(capsys, *argv, "--overwrite")
    assert code == 0, err
    assert (out / "NOTES.txt").read_text() == "mine" and (out / "README.md").exists()
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "README.md").write_text("my readme")
    code, err = cli(capsys, *argv[:-4], "--out", stranger, "--name", "m", "--overwrite")
    assert code == 2 and (stranger / "README.md").read_text() == "my readme"


# --------------------------------------------------------------------------- one lock rule

_HOLDER = """
import sys, time
from marxbot_mj.data.output import OutputKind, claim
kind = OutputKind(sys.argv[2], sys.argv[3], tuple(sys.argv[4].split(",")), resumable=True)
held = claim(sys.argv[1], kind)
print("held", flush=True)
time.sleep(120)
"""

_COMMANDS = {  # command: (its kind, its entries, argv after --out)
    "generate": ("dataset", "dataset.zarr", ["generate", "--runs", "2", "--no-figures"]),
    "train": ("training run", "config.json", ["train", "--max-epochs", "1", "--no-progress"]),
    "evaluate": ("evaluation", "metrics.json", [*EVAL, "--model", str(MODEL)]),
}


@pytest.mark.parametrize("command", list(_COMMANDS))
def test_a_second_writer_is_refused_naming_the_first_and_a_dead_ones_lock_is_gone(
    tmp_path, capsys, work, command
):
    kind, entries, argv = _COMMANDS[command]
    if command == "train":
        argv = [*argv, "--data", str(work["data"])]
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(out), kind, command, entries],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        code, err = cli(capsys, *argv, "--out", out)
        assert code == 2 and f"being written by process {holder.pid}" in err, err
    finally:
        holder.send_signal(signal.SIGKILL)  # dies holding the lock: the lock dies with it
        holder.wait()
    code, err = cli(capsys, *argv, "--out", out)
    assert code == 0, err  # positive control: no stale lock stays


# --------------------------------------------------------------------------- one checksum rule


def _flipped(work, tmp_path) -> Path:
    damaged = tmp_path / "damaged"
    shutil.copytree(work["data"], damaged)
    import zarr

    # One value changed in place, so the chunk still decodes: only the checksum can see it.
    array = zarr.open_group(damaged / "dataset.zarr", mode="r+")["data/applied_command"]
    value = array[75]
    value[0] = np.nextafter(value[0], np.float32(1))  # its last bit flipped
    array[75] = value
    return damaged


@pytest.mark.parametrize(
    "argv",
    [
        ["export", "{data}", "--format", "lerobot", "--out", "{tmp}/x"],
        ["export", "{data}", "--format", "robomimic", "--out", "{tmp}/x.hdf5"],
        ["generate", "--runs", "6", "--no-figures", "--threads", "1", "--out", "{data}"],
        ["train", "--data", "{data}", "--out", "{tmp}/run", "--max-epochs", "1", "--no-progress"],
    ],
    ids=["export-lerobot", "export-robomimic", "generate-resume", "train"],
)
def test_every_reader_refuses_a_flipped_byte_as_check_does(tmp_path, capsys, work, argv):
    if argv[0] == "export":
        pytest.importorskip("pyarrow" if "lerobot" in argv else "h5py")
    damaged = _flipped(work, tmp_path)
    code, err = cli(capsys, "check", damaged)
    assert code != 0 and "does not match its sha256" in err
    filled = [a.format(data=damaged, tmp=tmp_path) for a in argv]
    code, err = cli(capsys, *filled)
    assert code == 2 and "does not match its sha256" in err and "data/applied_command" in err, err
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.hdf5").exists()
    intact = tmp_path / "intact"  # positive control: the same command on an intact copy
    shutil.copytree(work["data"], intact)
    code, err = cli(capsys, *[a.format(data=intact, tmp=tmp_path / "ok") for a in argv])
    assert code == 0, err


# --------------------------------------------------------------------------- no late failures


def test_task2_demo_starts_are_placed_clear_of_the_station_for_every_seed():
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import DEMO_POSES, GenerateConfig, check_run_set, draw_run
    from marxbot_mj.world import constants as C
    from marxbot_mj.world.stations import station_distance

    would_overlap = 0
    for seed in range(252):
        for demo, poses in DEMO_POSES.items():
            check_run_set(GenerateConfig(EpisodeConfig(task="ring_goal"), len(poses), seed, demo))
        _, goal = draw_run("ring_goal", "demo-various", seed, 0)
        for r, bearing, _ in DEMO_POSES["demo-various"]:
            xy = goal[:2] + r * np.array([math.cos(bearing), math.sin(bearing)])
            would_overlap += station_distance(xy) < C.ROBOT_RADIUS
    assert would_overlap > 20  # the control: placed as the paper's, many would overlap


def test_a_failure_after_simulating_keeps_the_runs_and_says_how_to_go_on(
    tmp_path, capsys, monkeypatch
):
    from training.stages import evaluate as module

    def broken(*_, **__):
        raise ValueError("the metrics broke")

    out = tmp_path / "eval"
    monkeypatch.setattr(module, "closed_loop_metrics", broken)
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", out)
    assert code == 2 and "the metrics broke" in err and "run the same command again" in err
    monkeypatch.undo()
    from marxbot_mj.data.dataset import Dataset

    assert Dataset.open(out / "learned").complete and Dataset.open(out / "expert").complete
    started = time.perf_counter()
    code, err = cli(capsys, *EVAL, "--model", MODEL, "--out", out)
    assert code == 0, err
    assert "nothing left to simulate" in err or time.perf_counter() - started < 30


# --------------------------------------------------------------------------- messages


def test_the_message_nits_are_fixed(capsys):
    from marxbot_mj.episode.environment import load

    env = load("fixed_goal")
    env.reset()
    with pytest.raises(ValueError) as caught:
        env.step(np.array([np.nan, np.nan]))
    assert "got shape" not in str(caught.value) and "nan" in str(caught.value)
    with pytest.raises(SystemExit):
        main(["train", "--data", "x", "--out", "y", "--warmup", "inf"])
    err = capsys.readouterr().err
    assert "None" not in err and "[0, 1)" in err
    code, err = cli(capsys, *EVAL, "--model", REPO / "README.md", "--out", "/tmp/unused-out")
    assert code == 2 and "train --out README.md" not in err
