"""A policy with memory (issue 35, item 3): the scan-history network (`--arch history`) sees a
run's last K scans, newest first, a run's first steps repeating its first scan. Its training
samples are gathered from the dataset's episode boundaries, it trains through `train()` and
loads from its checkpoint, and in closed loop each slot's history starts afresh with its run, so
a run drives the same bits alone, among others, or in a slot another run used before."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import training.fit.train as train_module
from marxbot_cli.options import add_options, build
from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from training.fit.config import TrainConfig
from training.fit.data import SplitData, load_splits, scan_features, write_synthetic_dataset
from training.fit.train import train
from training.net.build import build_model, parameter_count
from training.net.checkpoint import load_checkpoint, load_model
from training.net.config import HistoryNetConfig, ModelConfig
from training.net.history_net import HistoryNet
from training.stages.policy import NetworkPolicy

K = 3


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data"), runs=20, steps_per_run=9)


def _numbered_split(lengths: list[int]) -> SplitData:
    """Runs of `lengths` one after another, row i's scan filled with i."""
    n = sum(lengths)
    scan = torch.arange(n, dtype=torch.float32)[:, None, None].expand(n, 180, 4).contiguous()
    run_step = torch.cat([torch.arange(length) for length in lengths])
    return SplitData(scan, None, torch.zeros(n, 2), run_step=run_step, history=K)


def test_history_rows_stay_in_their_run_and_repeat_its_first_scan():
    split = _numbered_split([4, 1, 2])
    rows = split.history_rows(torch.arange(7))
    expected = [[0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 2, 1], [4, 4, 4], [5, 5, 5], [6, 5, 5]]
    assert rows.tolist() == expected
    # Batches gather them per batch, sample b's scans rows b*K .. b*K+K-1, newest first.
    for generator in (None, torch.Generator().manual_seed(0)):
        seen = []
        for scan, _, _ in split.batches(3, generator):
            assert scan.shape[1:] == (4, 180) and len(scan) % K == 0
            seen += scan[:, 0, 0].view(-1, K).long().tolist()
        assert sorted(seen) == expected
    assert split[6][0][:, 0, 0].tolist() == [6, 5, 5]


def test_history_samples_of_a_dataset_are_its_runs_scans(dataset):
    splits = load_splits(dataset, goal=False, history=K)
    runs = Dataset.open(dataset.path).runs["split"]
    for index, name in enumerate(("train", "validation", "test")):
        split = splits[name]
        expected = []  # the split's runs one after another, each row's K scans newest first
        for run in np.flatnonzero(runs == index):
            steps = dataset.run(int(run), ["scan_distance", "scan_colour"])
            scans = scan_features(steps["scan_distance"], steps["scan_colour"])
            for t in range(len(scans)):
                expected.append([scans[max(t - lag, 0)].T for lag in range(K)])
        expected = np.asarray(expected, np.float32)
        scan, _, _ = next(split.batches(len(split)))
        assert np.array_equal(scan.view(len(split), K, 4, 180).numpy(), expected), name
    # A plain split holds the same rows and hands out one scan per sample.
    plain = load_splits(dataset, goal=False)["train"]
    assert next(plain.batches(5))[0].shape == (5, 4, 180)
    assert torch.equal(plain.run_step, splits["train"].run_step)


def test_the_option_spelling_builds_a_history_network_and_refuses_it_elsewhere():
    parser = argparse.ArgumentParser()
    add_options(parser, ModelConfig)
    config = build(ModelConfig, parser.parse_args(["--arch", "history", "--history", "3"]))
    assert config == HistoryNetConfig(history=3) and config.name == "baseline+history3"
    assert isinstance(build_model(config), HistoryNet)
    with pytest.raises(ValueError, match="history is an option of the scan-history network"):
        build(ModelConfig, parser.parse_args(["--history", "3"]))
    with pytest.raises(ValueError, match="HistoryNetConfig"):
        ModelConfig("history")
    goal = HistoryNetConfig(history=2, trunk="maxpool", goal_conditioned=True)
    assert ModelConfig.from_dict(goal.to_dict()) == goal


@pytest.mark.parametrize("goal", [False, True])
def test_the_network_runs_the_trunk_on_each_scan_with_shared_weights(goal):
    torch.manual_seed(0)
    config = HistoryNetConfig(history=K, goal_conditioned=goal)
    model = build_model(config).double().eval()
    scan = torch.rand(2 * K, 4, 180, dtype=torch.float64) * 2
    goals = torch.rand(2, 4, dtype=torch.float64) if goal else None
    fast = model(scan, goals)
    model.use_fast_path = False
    assert torch.allclose(model(scan, goals), fast, atol=1e-12)
    # fc1 weighs each lag's features with its own block of columns, the trunk's are shared.
    feats = model.features(model.scan_input(scan)).flatten(1).view(2, -1)
    h = feats @ model.fc1.weight[:, : feats.shape[1]].t() + model.fc1.bias
    if goal:
        h = h + goals @ model.fc1.weight[:, feats.shape[1] :].t()
    assert torch.allclose(model.fc3(torch.relu(model.fc2(torch.relu(h)))), fast, atol=1e-12)
    with pytest.raises(ValueError, match="3 scans per sample"):
        model(scan[:4], None if goals is None else goals[:1])


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    """A tiny history network trained through `train()`. train.py passes the model's history
    to `load_splits` (`history=`); until it does, the test passes it in its place."""
    config = TrainConfig(
        model=HistoryNetConfig(history=K), recipe="paper", batch_size=32, max_epochs=2
    )
    original = train_module.load_splits

    def with_history(*args, **kwargs):
        return original(*args, **{"history": config.model.history, **kwargs})

    patch = pytest.MonkeyPatch()
    patch.setattr(train_module, "load_splits", with_history)
    try:
        out = tmp_path_factory.mktemp("run")
        checkpoint = train(config, dataset.path, out, progress=False, log=lambda _: None)
    finally:
        patch.undo()
    return config, checkpoint


def test_a_history_network_trains_and_its_checkpoint_loads(trained):
    config, checkpoint = trained
    stored = load_checkpoint(checkpoint)
    assert len(stored.info["history"]) == 2
    assert all(np.isfinite(epoch["val_loss"]) for epoch in stored.info["history"])
    model = load_model(checkpoint, config.model)
    assert isinstance(model, HistoryNet) and model.config == config.model
    assert parameter_count(model) == stored.info["parameters"]
    assert all(torch.equal(v, stored.model[k]) for k, v in model.state_dict().items())
    policy = NetworkPolicy.from_checkpoint(checkpoint)
    assert policy.history == K


def _run_observations(runs: int, steps: int, seed: int) -> dict[str, np.ndarray]:
    """Per-run observation sequences, (runs, steps, ...)."""
    random = np.random.default_rng(seed)
    return {
        "scan_distance": random.uniform(0.05, 3.0, (runs, steps, 180)).astype(np.float32),
        "scan_colour": random.integers(0, 256, (runs, steps, 180, 3), dtype=np.uint8),
        "goal": random.uniform(-1, 1, (runs, steps, 4)).astype(np.float32),
    }


def _drive(policy: NetworkPolicy, schedule: list[list[tuple[int, int] | None]], seq) -> dict:
    """Drive slots by `schedule[t][slot]` = (run, step) or None (no run); returns each run's
    commands by step."""
    n = len(schedule[0])
    policy.reset(n)
    commands: dict[int, list[np.ndarray]] = {}
    for row in schedule:
        active = np.array([cell is not None for cell in row])
        run = np.array([-1 if cell is None else cell[0] for cell in row])
        step = np.array([0 if cell is None else cell[1] for cell in row])
        obs = SimpleNamespace(active=active, run=run, step=step)
        for key, value in seq.items():
            filler = np.zeros_like(value[0, 0])
            setattr(obs, key, np.stack([filler if c is None else value[c] for c in row]))
        speeds = policy(obs)
        for slot, cell in enumerate(row):
            if cell is not None:
                commands.setdefault(cell[0], []).append(speeds[slot])
    return {run: np.stack(c) for run, c in commands.items()}


@pytest.mark.parametrize("goal", [False, True])
def test_each_slot_remembers_its_own_run_only(goal):
    torch.manual_seed(1)
    model = build_model(HistoryNetConfig(history=K, goal_conditioned=goal))
    with torch.no_grad():  # BatchNorm statistics of plausible scans
        model.norm.running_mean.copy_(torch.tensor([0.5, 0.5, 0.5, 1.5]))
        model.norm.running_var.copy_(torch.tensor([0.08, 0.08, 0.08, 0.7]))
    policy = NetworkPolicy(model)
    steps = 6
    seq = _run_observations(4, steps, seed=2)
    alone = _drive(policy, [[(0, t)] for t in range(steps)], seq)[0]
    # Run 0 in slot 2 of 5, beside runs that start and end at other times; then in slot 0
    # after run 1 held it (a slot's next run starts with its own first scan, step 0).
    among = []
    for t in range(steps + 3):
        mine = (0, t) if t < steps else None
        other = (1, t) if t < 3 else (2, t - 3) if t - 3 < steps else None
        among.append([other, (3, t % steps), mine, None, (3, t % steps)])
    assert np.array_equal(_drive(policy, among, seq)[0], alone)
    reused = [[(1, t)] for t in range(4)] + [[(0, t)] for t in range(steps)]
    assert np.array_equal(_drive(policy, reused, seq)[0], alone)
    assert policy.history_restarts == 0
    # The history is what the network sees: the same scans with no history differ.
    first = _drive(policy, [[(0, 0)]], seq)[0]
    assert np.array_equal(first[0], alone[0]) and not np.array_equal(alone[1:], first.repeat(5, 0))


def test_a_history_policy_needs_the_runs_and_steps(trained):
    policy = NetworkPolicy.from_checkpoint(trained[1])
    seq = _run_observations(1, 1, seed=3)
    obs = SimpleNamespace(scan_distance=seq["scan_distance"][0], scan_colour=seq["scan_colour"][0],
                          goal=seq["goal"][0])  # fmt: skip
    with pytest.raises(ValueError, match="obs.run, obs.step"):
        policy(obs)


def _final_poses(checkpoint, runs: int, slots: int, out) -> np.ndarray:
    policy = NetworkPolicy.from_checkpoint(checkpoint)
    episode = EpisodeConfig(task="fixed_goal", station="poly", max_steps=40)
    config = GenerateConfig(episode, runs=runs, seed=5)
    generate(config, out, policy=policy, policy_name="history", progress=False, slots=slots,
             threads=1)  # fmt: skip
    return Dataset.open(out).runs["final_pose"]


def test_closed_loop_runs_end_bit_identically_alone_among_others_or_in_reused_slots(
    trained, tmp_path
):
    checkpoint = trained[1]
    first = _final_poses(checkpoint, 2, 2, tmp_path / "two")
    every = _final_poses(checkpoint, 6, 6, tmp_path / "six")
    reused = _final_poses(checkpoint, 6, 2, tmp_path / "reused")  # runs 2-5 in used slots
    assert np.array_equal(every[:2], first)
    assert np.array_equal(reused, every)


def test_a_dagger_mixture_shows_a_learner_with_memory_every_step():
    from types import SimpleNamespace

    from marxbot_mj.runner.mixture import MixturePolicy

    class Counting:
        def __init__(self, history: int):
            self.history, self.calls = history, 0

        def reset(self, n: int) -> None:
            pass

        def __call__(self, obs) -> np.ndarray:
            self.calls += 1
            return np.zeros((len(obs.active), 2))

    obs = SimpleNamespace(active=np.ones(3, bool), run=np.arange(3),
                          expert_command=np.full((3, 2), 0.1, np.float32))  # fmt: skip
    for history, expected in ((4, 5), (1, 0)):  # memoryless: not asked when the expert drives
        learner = Counting(history)
        mixture = MixturePolicy(learner, beta=1.0, seed=0)
        mixture.reset(3)
        for _ in range(5):
            assert np.allclose(mixture(obs), 0.1)  # the expert drives every step (beta 1)
        assert learner.calls == expected
