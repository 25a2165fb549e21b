"""A run's outcome does not depend on its neighbours (issue 32, item 6).

The learned controller drives all of a lane's runs with one batched call per control step; its
command for one run must be the same bits whatever other runs share that call, how many there
are, where in the batch the run sits and how many threads torch uses. Then a run of an
evaluation ends at the same pose whether 10, 100 or 1000 runs are evaluated (the batch holds
min(runs, 1000) slots, split into two lanes, and shrinks as runs finish)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from training.stages.policy import NetworkPolicy

MODELS = Path(__file__).resolve().parents[1] / "models"
NETWORKS = ("task1-poly", "task2-poly")  # a scan network, and the pose network (4 turned copies)


@pytest.fixture(scope="module", params=NETWORKS)
def policy(request) -> NetworkPolicy:
    return NetworkPolicy.from_checkpoint(MODELS / request.param)


def _observations(n: int, seed: int) -> SimpleNamespace:
    """`n` rows of plausible observations: ranges 5 cm - 3 m, any colour, goals in the ring."""
    random = np.random.default_rng(seed)
    yaw = random.uniform(-np.pi, np.pi, n)
    goal = np.stack([random.uniform(0.2, 0.8, n), random.uniform(-0.5, 0.5, n)], 1)
    return SimpleNamespace(
        scan_distance=random.uniform(0.05, 3.0, (n, 180)).astype(np.float32),
        scan_colour=random.integers(0, 256, (n, 180, 3), dtype=np.uint8),
        goal=np.concatenate([goal, np.stack([np.cos(yaw), np.sin(yaw)], 1)], 1).astype(np.float32),
    )


def _rows(obs: SimpleNamespace, index: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(**{key: value[index] for key, value in vars(obs).items()})


def _among(row: SimpleNamespace, others: SimpleNamespace, n: int, positions: tuple[int, ...]):
    """A batch of `n` rows: `others`' first n, with copies of `row` (one row) at `positions`."""
    batch = _rows(others, np.arange(n))
    for key, value in vars(row).items():
        getattr(batch, key)[list(positions)] = value[0]
    return batch


def test_a_rows_speeds_are_the_same_bits_alone_or_among_10_100_or_1000_rows(policy):
    probes, others = _observations(2, seed=1), _observations(1000, seed=2)
    for k in range(len(probes.goal)):
        row = _rows(probes, [k])
        alone = policy(row)[0]
        assert alone.shape == (2,) and np.all(np.abs(alone) <= 0.3 + 1e-6)
        for n, positions in (
            (10, (0, 4, 9)),
            (100, (0, 31, 32, 63, 99)),
            (1000, (1, 15, 64, 500, 997, 999)),
        ):
            speeds = policy(_among(row, others, n, positions))[list(positions)]
            assert np.array_equal(speeds, np.tile(alone, (len(positions), 1))), (k, n, speeds)


def test_every_rows_speeds_are_the_same_wherever_it_sits_and_on_any_thread_count(policy):
    obs = _observations(1000, seed=3)
    speeds = policy(obs)
    for shift in (1, 13):  # each row at another position, among other neighbours
        order = np.roll(np.arange(1000), shift)
        assert np.array_equal(policy(_rows(obs, order)), speeds[order]), shift
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1 if threads > 1 else 2)
        assert np.array_equal(policy(obs), speeds)
    finally:
        torch.set_num_threads(threads)


def test_only_the_running_slots_are_evaluated_and_each_as_when_all_run(policy):
    obs = _observations(100, seed=4)
    every = policy(obs)
    obs.active = np.random.default_rng(5).uniform(size=100) < 0.3
    speeds = policy(obs)
    assert np.array_equal(speeds[obs.active], every[obs.active])
    assert np.all(speeds[~obs.active] == 0.0)
    obs.active[:] = False
    assert np.array_equal(policy(obs), np.zeros((100, 2)))


def _final_poses(name: str, runs: int, out: Path) -> np.ndarray:
    """The final poses of `runs` closed-loop runs of a released controller (seed 123), driven as
    `training.stages.evaluate` drives it: in the episode its training data played."""
    policy = NetworkPolicy.from_checkpoint(MODELS / name)
    trained_on = policy.info["dataset"]
    episode = EpisodeConfig(
        **{
            **trained_on.get("episode", {}),
            "task": trained_on["task"],
            "station": trained_on["station"],
        }
    )
    config = GenerateConfig(episode, runs=runs, seed=123)
    generate(config, out, policy=policy, policy_name=name, progress=False)
    return Dataset.open(out).runs["final_pose"]


def _check_runs_end_the_same(name: str, counts: tuple[int, ...], tmp_path: Path) -> None:
    first = _final_poses(name, counts[0], tmp_path / str(counts[0]))
    for runs in counts[1:]:
        final = _final_poses(name, runs, tmp_path / str(runs))[: counts[0]]
        differ = np.flatnonzero(~np.all(final == first, axis=1))
        assert len(differ) == 0, (
            f"{name}: runs {differ.tolist()} end elsewhere among {runs} runs than among "
            f"{counts[0]}, up to {np.abs(final - first)[:, :2].max() * 1000:.3g} mm"
        )


def test_closed_loop_runs_end_bit_identically_among_10_or_100_runs(tmp_path):
    _check_runs_end_the_same("task1-poly", (10, 100), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "counts"), [("task1-poly", (10, 40, 1000)), ("task2-poly", (10, 20, 100))]
)
def test_closed_loop_runs_end_bit_identically_among_up_to_1000_runs(name, counts, tmp_path):
    _check_runs_end_the_same(name, counts, tmp_path)
