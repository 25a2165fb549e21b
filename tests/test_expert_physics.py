"""The experts in MuJoCo physics through the batched runner (slow: 2000 runs per case)."""

import numpy as np
import pytest

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.generate import GenerateConfig, generate


def _pinned(out) -> int:
    """Runs that end touching the station without having reached the goal."""
    ds = Dataset.open(out)
    contact = ds.steps(keys=["station_contact"])["station_contact"]
    last = contact[ds.episode_ends - 1]
    return int((last & ~ds.runs["reached"]).sum())


@pytest.mark.slow
@pytest.mark.parametrize("station", ["mono", "poly"])
@pytest.mark.parametrize("seed", [0, 1])
def test_smooth_expert_reaches_999_permille_of_2000_task1_runs(station, seed, tmp_path):
    config = GenerateConfig(EpisodeConfig(station=station), runs=2000, seed=seed)  # 'smooth'
    summary = generate(config, tmp_path, progress=False)
    assert summary["reached_fraction"] >= 0.999, summary
    assert summary["station_contact_fraction"] <= 0.002, summary  # 'clearance': 0.2 %
    assert 70 <= summary["steps_to_goal"]["median"] <= 100, summary  # unicycle: 84
    assert summary["steps_to_goal"]["max"] <= 200


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_smooth_expert_reaches_99_percent_of_2000_ring_goals(seed, tmp_path):
    config = GenerateConfig(EpisodeConfig(task="ring_goal"), runs=2000, seed=seed)
    summary = generate(config, tmp_path, progress=False)
    assert summary["reached_fraction"] >= 0.99, summary  # the paper's law: 88 %
    assert summary["station_contact_fraction"] <= 0.01, summary
    assert _pinned(tmp_path) == 0


def test_smooth_expert_converges_from_off_path_starts_in_physics():
    """A few starts the expert never visits itself: beside, past and turned round at the goal,
    deep in the cavity facing in, and stalled 3 mm beside the goal."""
    from marxbot_mj.world.constants import FIXED_GOAL

    g = FIXED_GOAL
    starts = np.array(
        [
            [g[0] - 0.01, 0.002, g[2]],  # 1 cm past, 2 mm off the axis
            [g[0] - 0.004, 0.0, g[2] - 0.1],  # 4 mm past, 6 deg off
            [g[0] + 0.02, -0.04, 0.5],  # beside, facing away
            [g[0], 0.003, g[2]],  # stalled beside the goal
            [0.12, 0.0, np.pi + 0.2],  # deep in the cavity, facing in
            [g[0] + 0.05, 0.05, -2.0],
        ]
    )
    runner = BatchRunner(EpisodeConfig(expert="smooth"), 6, threads=1)
    results = {run: r for run, _, r in runner.run(starts, np.tile(g, (6, 1)))}
    assert all(results[i]["reached"] for i in range(6)), results


def test_the_experts_go_round_the_station_where_the_paper_law_drives_into_it():
    """Starts behind the back wall: the paper's law drives into it, ours go round."""
    from marxbot_mj.world.constants import FIXED_GOAL

    starts = np.array([[-0.45, 0.05, 0.0], [-0.5, -0.1, 0.3], [-0.35, 0.12, -0.2]])
    goals = np.tile(FIXED_GOAL, (3, 1))
    reached = {}
    for name in ("paper", "clearance", "smooth"):
        runner = BatchRunner(EpisodeConfig(expert=name), 3)
        results = {run: result for run, _, result in runner.run(starts, goals)}
        reached[name] = [results[i]["reached"] for i in range(3)]
    assert not any(reached["paper"]) and all(reached["clearance"]) and all(reached["smooth"])


def test_our_experts_drive_out_of_the_cavity_first():
    """The paper's demo start in the station's cavity facing out (1 cm clear of the back wall):
    turning between the arms pins the robot; driving out first reaches the goal."""
    from marxbot_mj.world.constants import FIXED_GOAL

    for name in ("clearance", "smooth"):
        runner = BatchRunner(EpisodeConfig(expert=name), 1)
        start = np.array([[0.025, 0.0, 0.0]])
        [(_, _, result)] = list(runner.run(start, np.array([FIXED_GOAL])))
        assert result["reached"], (name, result)


def test_an_expert_is_built_from_its_config():
    from marxbot_mj.episode.rules import expert_config

    assert type(Expert(expert_config("smooth", "fixed_goal"))).__name__ != "Expert"
