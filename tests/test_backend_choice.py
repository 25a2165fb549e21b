"""Choosing the simulation (`--backend`, `--backend-device`, `--substeps`): what each command
accepts and refuses, what datasets and metrics record of it, and that a dataset is never resumed
on another backend. The Warp backend's agreement with MuJoCo's: tests/test_warp_backend.py."""

from __future__ import annotations

import importlib.util
import json

import pytest
import zarr

from marxbot_cli.main import main
from marxbot_mj.data.dataset import Dataset, DatasetError
from marxbot_mj.data.writer import DatasetWriter
from marxbot_mj.episode.environment import load
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.backend import BACKENDS, Simulator
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.generate import dataset_attrs, generate
from marxbot_mj.world import constants as C
from marxbot_mj.world.scene import build_model

HAS_WARP = importlib.util.find_spec("mujoco_warp") is not None


def test_the_simulator_is_checked_before_anything_runs():
    assert Simulator() == Simulator("mujoco", None)
    assert set(BACKENDS) == {"mujoco", "warp"}
    with pytest.raises(ValueError, match="unknown backend .bullet.: choose one of mujoco, warp"):
        Simulator("bullet")
    with pytest.raises(ValueError, match="--backend-device cuda:0 is for the warp backend"):
        Simulator("mujoco", "cuda:0")
    if not HAS_WARP:
        with pytest.raises(ValueError, match=r"pip install 'marxbot-mj\[gpu\]'"):
            Simulator("warp")


def test_the_commands_offer_and_check_the_backend(tmp_path, capsys):
    for command in (["generate"], ["evaluate"], ["dagger"], ["bench", "generate"]):
        with pytest.raises(SystemExit):
            main([*command, "--help"])
        help_text = capsys.readouterr().out
        assert "--backend {mujoco,warp}" in help_text and "--backend-device" in help_text, command
    argv = ["generate", "--runs", "2", "--out", str(tmp_path / "d"), "--backend-device", "cuda"]
    with pytest.raises(SystemExit) as caught:
        main(argv)
    assert caught.value.code == 2 and "add --backend warp" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # refused before anything was written
    ray = ["generate", "--runs", "2", "--out", str(tmp_path / "r"), "--ray", "local"]
    with pytest.raises(SystemExit) as caught:
        main([*ray, "--backend", "warp", "--backend-device", "cpu"])
    assert caught.value.code == 2
    assert "--ray simulates its shards on the mujoco backend" in capsys.readouterr().err or (
        not HAS_WARP
    )


def _begin(out, config: GenerateConfig, simulation: dict | None) -> None:
    """An empty dataset of `config` begun on `simulation` (None: as before it was recorded)."""
    attrs = dataset_attrs(config, build_model(config.episode.station, rangefinders=False))
    if simulation is None:
        del attrs["simulation"]
    else:
        attrs["simulation"] = simulation
    DatasetWriter(out, attrs).close()


def test_a_dataset_records_its_backend_and_is_resumed_only_on_it(tmp_path):
    config = GenerateConfig(EpisodeConfig(), runs=3, seed=4)
    generate(config, tmp_path / "d", threads=1, progress=False)
    made = Dataset.open(tmp_path / "d")
    assert made.simulation == made.attrs["simulation"] == {"backend": "mujoco", "device": "cpu"}
    # Begun on another backend: never extended with these runs.
    _begin(tmp_path / "warp", config, {"backend": "warp", "device": "cuda:0"})
    with pytest.raises(DatasetError, match=r"simulated on the warp backend \(cuda:0\)"):
        generate(config, tmp_path / "warp", threads=1, progress=False)
    # Begun before backends were recorded: MuJoCo's, resumed as before.
    _begin(tmp_path / "old", config, None)
    generate(config, tmp_path / "old", threads=1, progress=False)
    old = Dataset.open(tmp_path / "old")
    assert "simulation" not in old.attrs and old.simulation == made.simulation
    assert old.identity == made.identity  # the same runs, named as before
    # The record is under the attributes' checksum: edited afterwards, the dataset is damaged.
    zarr.open_group(made.store, mode="r+").attrs["simulation"] = {"backend": "warp"}
    with pytest.raises(DatasetError, match="attributes .* changed after it was written"):
        Dataset.open(tmp_path / "d")


def test_metrics_name_the_backend(tmp_path):
    out = tmp_path / "e"
    argv = ["evaluate", "--model", "models/task1-poly", "--out", str(out), "--runs", "2",
            "--no-demos", "--no-figures", "--threads", "1"]  # fmt: skip
    assert main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["simulation"] == {"backend": "mujoco", "device": "cpu"}


# --- substeps ---------------------------------------------------------------------------------


def test_substeps_set_the_timestep_and_are_recorded_only_when_changed():
    assert "substeps" not in EpisodeConfig().to_dict()  # every record made so far reads as before
    assert EpisodeConfig(substeps=5).to_dict()["substeps"] == 5
    with pytest.raises(ValueError, match="substeps must be"):
        EpisodeConfig(substeps=0)
    runner = BatchRunner(EpisodeConfig(substeps=5), 2, threads=1)
    assert runner.model.opt.timestep == pytest.approx(C.CONTROL_TIMESTEP / 5)
    assert runner.lanes[0].substeps == 5
    default = BatchRunner(EpisodeConfig(), 2, threads=1)
    assert default.model.opt.timestep == 0.01 and default.lanes[0].substeps == C.SUBSTEPS
    env = load("fixed_goal", station="mono", seed=1, substeps=2)
    assert env.physics.timestep() == pytest.approx(0.05)
    assert env.control_timestep() == pytest.approx(C.CONTROL_TIMESTEP)


def test_evaluate_plays_the_substeps_asked_and_records_them(tmp_path):
    """`evaluate --substeps K`: both drivers' runs at K physics steps per control step
    (default: the training data's, the released controllers' 10)."""
    out = tmp_path / "e"
    argv = ["evaluate", "--model", "models/task1-poly", "--out", str(out), "--runs", "2",
            "--no-demos", "--no-figures", "--threads", "1", "--substeps", "5"]  # fmt: skip
    assert main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["substeps"] == 5
    for driver in ("expert", "learned"):
        assert Dataset.open(out / driver).config["substeps"] == 5
    with pytest.raises(SystemExit):
        main([*argv[:-2], "--substeps", "0", "--out", str(tmp_path / "f")])
