"""The registries are the seams: a task, a station and a policy registered from this module
alone, with no edit to the packages, run through generate -> train -> evaluate."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch
from torch import nn

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig, draw_runs
from marxbot_mj.episode.tasks.base import Task, finite_goal
from marxbot_mj.runner.generate import generate
from marxbot_mj.world import stations
from marxbot_mj.world.assets import mjcf_dir
from marxbot_mj.world.scene import build_model
from training.fit.config import TrainConfig
from training.fit.train import train
from training.net.build import build_model as build_network
from training.net.config import (
    Architecture,
    ModelConfig,
    architecture,
    register_architecture,
    unregister_architecture,
)
from training.stages.config import EvaluateConfig
from training.stages.evaluate import evaluate


@dataclass(frozen=True)
class ArcGoal(Task):
    """Goals on a 0.8 m arc in front of the station, facing it."""

    radius: float = 0.8

    def sample_goal(self, random: np.random.RandomState) -> np.ndarray:
        bearing = random.uniform(-math.pi / 3, math.pi / 3)
        return np.array([self.radius * math.cos(bearing), self.radius * math.sin(bearing),
                         bearing + math.pi])  # fmt: skip

    def check_goal(self, goal):
        return finite_goal(goal)

    @property
    def goal_bound(self) -> float:
        return self.radius


@dataclass(frozen=True)
class TinyConfig(ModelConfig):
    width: int = field(default=16, metadata={"help": "hidden units"})


class TinyNet(nn.Module):
    """An MLP on the flattened scan (and goal): a policy family of its own."""

    def __init__(self, config: TinyConfig):
        super().__init__()
        self.config = config
        inputs = 4 * 180 + (4 if config.goal_conditioned else 0)
        self.hidden = nn.Linear(inputs, config.width)
        self.fc3 = nn.Linear(config.width, 2)  # the output layer, by the registry's contract

    def forward_parts(self, scan, goal=None, turns=None):
        x = scan.flatten(1) if goal is None else torch.cat([scan.flatten(1), goal], 1)
        return self.fc3(torch.relu(self.hidden(x))), None

    def forward(self, scan, goal=None):
        return self.forward_parts(scan, goal)[0]

    def training_output(self, scan, goal, turns=None):
        return self.forward(scan, goal)


@pytest.fixture
def registered(tmp_path):
    text = (mjcf_dir() / stations.REFERENCE_FILE).read_text()
    blue = text.replace('rgba="0.839 0.153 0.157 1"', 'rgba="0.1 0.2 0.9 1"')
    (tmp_path / "blue_station.xml").write_text(blue)
    station = stations.register(
        stations.Station("blue", "blue-armed", "test", mjcf=str(tmp_path / "blue_station.xml"))
    )
    task = tasks.register(ArcGoal("arc_goal", "test", "reach the arc", "marxbot_mj/ArcGoal-v0",
                                  docking=False, goal_conditioned=True))  # fmt: skip
    arch = register_architecture(Architecture("tiny", "test", f"{__name__}:TinyNet", TinyConfig))
    yield task, station, arch
    tasks.unregister("arc_goal")
    stations.unregister("blue")
    unregister_architecture("tiny")


def test_registries_refuse_what_they_cannot_serve(registered, tmp_path):
    with pytest.raises(ValueError, match="registered already"):
        tasks.register(registered[0])
    with pytest.raises(ValueError, match="unknown task 'nowhere': choose one of .*arc_goal"):
        tasks.get("nowhere")
    moved = (mjcf_dir() / stations.REFERENCE_FILE).read_text().replace("0.03 0.15", "0.05 0.15")
    (tmp_path / "moved.xml").write_text(moved)
    with pytest.raises(ValueError, match="another shape"):
        stations.register(stations.Station("moved", "", "", mjcf=str(tmp_path / "moved.xml")))
    with pytest.raises(ValueError, match="unknown arch 'wide': choose one of .*tiny"):
        architecture("wide")


def test_a_registered_station_compiles_with_its_own_colours(registered):
    import mujoco

    model = build_model("blue")
    arm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "station_arm_left")
    np.testing.assert_allclose(model.mat_rgba[model.geom_matid[arm], :3], [0.1, 0.2, 0.9])
    assert stations.identify(stations.get("blue").colours).name == "blue"


def test_generate_train_evaluate_on_registered_task_station_and_policy(registered, tmp_path):
    episode = EpisodeConfig(task="arc_goal", station="blue", expert="replanning", max_steps=150)
    initial, goals = draw_runs("arc_goal", "uniform", 3, 12)
    assert np.allclose(np.hypot(goals[:, 0], goals[:, 1]), 0.8)
    data = tmp_path / "data"
    generate(GenerateConfig(episode, runs=12, seed=3), data, progress=False)
    ds = Dataset.open(data)
    assert ds.config["task"] == "arc_goal" and ds.config["station"] == "blue"
    seen = ds.steps(keys=["scan_colour"])["scan_colour"].astype(int)
    assert (np.abs(seen - np.array([0.1, 0.2, 0.9]) * 255).max(axis=-1) <= 1).any()  # blue arm

    config = TrainConfig(TinyConfig("tiny", goal_conditioned=True, width=8), max_epochs=2)
    checkpoint = train(config, data, tmp_path / "run", progress=False, log=lambda _: None)
    assert isinstance(build_network(config.model), TinyNet)

    metrics = evaluate(
        checkpoint, tmp_path / "eval", EvaluateConfig(runs=4, seed=9, demos=False, figures=False)
    )
    assert metrics["task"] == "arc_goal" and metrics["station"] == "blue"
    assert metrics["learned"]["runs"] == metrics["expert"]["runs"] == 4
    assert metrics["expert"]["success_docking"] > 0  # the expert serves the new task
