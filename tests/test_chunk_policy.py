"""The action-chunking family (issue 35, item 3; `--arch chunk`, after ACT): the network predicts
a run's next K commands from the current scan, trained on the expert's next K commands of the
same run (the last one repeated past the run's end); in closed loop ACT's temporal ensemble
blends the overlapping chunks per slot, started afresh with each run, so a run drives the same
bits alone, among others, in a reused slot, or through its ONNX export."""

from __future__ import annotations

import argparse
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from marxbot_cli.options import add_options, build
from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from marxbot_mj.runner.mixture import MixturePolicy
from training.fit.config import TrainConfig
from training.fit.data import SplitData, load_splits, scan_features, write_synthetic_dataset
from training.fit.targets import TargetScale
from training.fit.train import train
from training.net.build import build_model, forward_macs, parameter_count
from training.net.checkpoint import load_checkpoint, load_model
from training.net.chunk_net import ChunkNet
from training.net.config import ChunkNetConfig, ModelConfig
from training.stages.ensemble import TemporalEnsemble, ensemble_weights
from training.stages.policy import NetworkPolicy

K = 4


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data"), runs=40, steps_per_run=10)


def test_targets_are_the_runs_next_commands_the_last_repeated_at_its_end():
    run_step = torch.tensor([0, 1, 2, 3, 0, 0, 1])  # runs of 4, 1 and 2 rows
    target = torch.arange(14, dtype=torch.float32).view(7, 2)  # row i: (2i, 2i + 1)
    split = SplitData(torch.zeros(7, 180, 4), None, target, run_step=run_step)
    rows = [[0, 1, 2], [1, 2, 3], [2, 3, 3], [3, 3, 3], [4, 4, 4], [5, 6, 6], [6, 6, 6]]
    assert split.chunk_rows(3).tolist() == rows
    expected = torch.stack([target[r].reshape(-1) for r in rows])
    assert torch.equal(split.command_targets(3), expected)
    assert split.command_targets(1) is target


def test_targets_of_a_dataset_stay_in_their_run(dataset):
    splits = load_splits(dataset, goal=False)
    runs = Dataset.open(dataset.path).runs["split"]
    for index, name in enumerate(("train", "validation")):
        expected = []
        for run in np.flatnonzero(runs == index):
            command = dataset.run(int(run), ["expert_command_clamped"])["expert_command_clamped"]
            for t in range(len(command)):
                expected.append([command[min(t + j, len(command) - 1)] for j in range(K)])
        expected = np.asarray(expected, np.float32).reshape(len(expected), 2 * K)
        assert np.array_equal(splits[name].command_targets(K).numpy(), expected), name


def test_the_option_spelling_builds_a_chunk_network_and_refuses_it_elsewhere():
    parser = argparse.ArgumentParser()
    add_options(parser, ModelConfig)
    args = ["--arch", "chunk", "--chunk", "5", "--trunk", "maxpool", "--goal-conditioned"]
    config = build(ModelConfig, parser.parse_args(args))
    assert config == ChunkNetConfig(chunk=5, trunk="maxpool", goal_conditioned=True)
    assert config.name == "maxpool+chunk5+goal" and isinstance(build_model(config), ChunkNet)
    assert ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="chunk is an option of the action-chunking network"):
        build(ModelConfig, parser.parse_args(["--chunk", "5"]))
    with pytest.raises(ValueError, match="chunk is an option of the action-chunking network"):
        build(ModelConfig, parser.parse_args(["--arch", "history", "--chunk", "5"]))
    with pytest.raises(ValueError, match="ChunkNetConfig"):
        ModelConfig("chunk")
    with pytest.raises(ValueError, match="goal joins at fc1"):
        ChunkNetConfig(goal_conditioned=True, goal_join="pose")
    assert ChunkNetConfig(ensemble_decay=-0.5).name == "baseline+chunk8+m-0.5"
    macs = forward_macs(ChunkNetConfig(chunk=K))
    assert macs["fc3"] == 128 * 2 * K and macs["conv1"] == forward_macs(ModelConfig())["conv1"]


def test_the_network_is_the_papers_with_k_commands_out():
    torch.manual_seed(0)
    model = build_model(ChunkNetConfig(chunk=K, goal_conditioned=True)).double().eval()
    scan, goal = torch.rand(3, 4, 180, dtype=torch.float64) * 2, torch.rand(3, 4).double()
    every = model.forward_parts(scan, goal)[0]
    assert every.shape == (3, 2 * K) and torch.equal(model(scan, goal), every[:, :2])
    assert torch.equal(model.commands(scan, goal).reshape(3, -1), every)
    # The target scale folds into each command's pair of fc3 rows as into the lone fc3's.
    scale = TargetScale("velocities", torch.rand(50, 2) * 0.3)
    state = model.state_dict()
    folded = build_model(model.config).double().eval()
    folded.load_state_dict(scale.folded(state))
    wheels = folded.forward_parts(scan, goal)[0]
    assert torch.allclose(wheels, scale.to_wheels(every), atol=1e-12)
    assert torch.allclose(scale.to_z(wheels), every, atol=1e-12)
    back = scale.unfolded(scale.folded(state))
    assert all(torch.allclose(back[k], state[k], atol=1e-12) for k in state)


def _by_hand(chunks: dict[int, np.ndarray], t: int, decay: float) -> np.ndarray:
    """Step t's command: the chunks made at max(0, t-K+1) .. t, oldest first, each's command
    for step t weighted exp(-m i), i = 0 the oldest, normalised."""
    made = [s for s in range(max(0, t - K + 1), t + 1) if s in chunks]
    weights = [math.exp(-decay * i) for i in range(len(made))]
    total = sum(weights)
    return sum(w / total * chunks[s][t - s] for w, s in zip(weights, made, strict=True))


@pytest.mark.parametrize("decay", [0.01, 0.7, -0.3])
def test_the_ensemble_is_acts_weighted_mean_by_hand(decay):
    assert np.allclose(ensemble_weights(3, decay)[2], np.exp(-decay * np.arange(3)) /
                       np.exp(-decay * np.arange(3)).sum())  # fmt: skip
    random = np.random.default_rng(0)
    ensemble = TemporalEnsemble(K, decay)
    chunks = {t: random.uniform(-0.3, 0.3, (K, 2)) for t in range(9)}
    other = {t: random.uniform(-0.3, 0.3, (K, 2)) for t in range(9)}
    ensemble.allocate(3)
    for t in range(9):
        # Slot 0 runs run 7 throughout; slot 2 runs run 5, then run 6 from step 5 on, with
        # steps 0 .. 3 (its chunks of run 5 must not count); slot 1 is idle.
        step = np.array([t, 0, t if t < 5 else t - 5])
        obs = SimpleNamespace(scan_distance=np.zeros((3, 180)), run=np.array([7, -1, 5 + (t >= 5)]),
                              step=step)  # fmt: skip
        blended = ensemble(obs, np.array([0, 2]), np.stack([chunks[t], other[t]]))
        assert np.allclose(blended[0], _by_hand(chunks, t, decay), rtol=0, atol=1e-15)
        fresh = {s - 5: other[s] for s in range(5, t + 1)} if t >= 5 else other
        assert np.allclose(blended[1], _by_hand(fresh, step[2], decay), rtol=0, atol=1e-15)
    # A slot that skipped a step blends what is left within K; one called twice at a step has
    # that step's chunk replaced.
    ensemble.allocate(1)
    obs = SimpleNamespace(scan_distance=np.zeros((1, 180)), run=np.array([1]))
    seen = {}
    for t, chunk in ((0, chunks[0]), (1, chunks[1]), (3, chunks[2]), (3, chunks[3])):
        seen[t] = chunk
        blended = ensemble(SimpleNamespace(**vars(obs), step=np.array([t])), np.array([0]),
                           chunk[None])  # fmt: skip
    assert np.allclose(blended[0], _by_hand({0: chunks[0], 1: chunks[1], 3: chunks[3]}, 3, decay))


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    """A tiny chunking network trained through `train()` on the synthetic runs."""
    config = TrainConfig(model=ChunkNetConfig(chunk=K), batch_size=32, max_epochs=6)
    out = tmp_path_factory.mktemp("run")
    return config, train(config, dataset.path, out, progress=False, log=lambda _: None)


def test_training_lowers_the_loss_and_the_checkpoint_loads(trained):
    config, checkpoint = trained
    stored = load_checkpoint(checkpoint)
    history = stored.info["history"]
    assert len(history) == 6
    # The synthetic runs' scans are drawn anew every step, so only this step's command can be
    # learned from the scan (the loss's floor is about (K - 1) / K of its start): it is.
    losses = [epoch["train_loss"] for epoch in history]
    assert all(b < a for a, b in zip(losses, losses[1:], strict=False))
    assert losses[-1] < 0.9 * losses[0] and history[-1]["val_loss"] < history[0]["val_loss"]
    assert history[-1]["val_r2_angular"] > 0.9 > history[0]["val_r2_angular"]
    model = load_model(checkpoint, config.model)
    assert isinstance(model, ChunkNet) and model.config == config.model
    assert parameter_count(model) == stored.info["parameters"]
    assert all(torch.equal(v, stored.model[k]) for k, v in model.state_dict().items())
    policy = NetworkPolicy.from_checkpoint(checkpoint)
    assert policy.chunk == policy.history == K and policy.ensemble.decay == 0.01
    # A DAgger mixture shows it every step (its chunks are of the run it would drive).
    obs = SimpleNamespace(active=np.ones(2, bool), run=np.arange(2), step=np.zeros(2, int),
                          expert_command=np.zeros((2, 2), np.float32),
                          scan_distance=np.full((2, 180), 1.0, np.float32),
                          scan_colour=np.zeros((2, 180, 3), np.uint8),
                          goal=np.zeros((2, 4), np.float32))  # fmt: skip
    mixture = MixturePolicy(policy, beta=1.0, seed=0)
    mixture.reset(2)
    mixture(obs)
    assert (policy.ensemble._made[:, 0] == 0).all()


def _observations(n: int, seed: int) -> SimpleNamespace:
    random = np.random.default_rng(seed)
    return SimpleNamespace(
        scan_distance=random.uniform(0.05, 3.0, (n, 180)).astype(np.float32),
        scan_colour=random.integers(0, 256, (n, 180, 3), dtype=np.uint8),
        goal=random.uniform(-1, 1, (n, 4)).astype(np.float32),
    )


def _drive(policy, steps: int, n: int, positions: list[int], probe, others) -> np.ndarray:
    """`steps` calls on `n` slots, the probe's run in slots `positions` (run 0), the others'
    runs elsewhere; the probe slots' commands (steps, len(positions), 2)."""
    policy.reset(n)
    out = []
    for t in range(steps):
        obs = SimpleNamespace(**{k: v[t * n : (t + 1) * n].copy() for k, v in vars(others).items()})
        for key, value in vars(probe).items():
            getattr(obs, key)[positions] = value[t]
        obs.run = np.arange(n) + 1
        obs.run[positions] = 0  # copies of one run: the same scans, so the same commands
        obs.step = np.full(n, t)
        out.append(policy(obs)[positions])
    return np.stack(out)


def test_a_runs_commands_are_the_same_bits_among_1_10_or_100_runs_and_on_any_threads(trained):
    policy = NetworkPolicy.from_checkpoint(trained[1])
    steps = 6
    probe, others = _observations(steps, seed=1), _observations(100 * steps, seed=2)
    alone = _drive(policy, steps, 1, [0], probe, others)[:, 0]
    # Step 0 applies its chunk's first command; later steps blend the chunks made before.
    scans = torch.from_numpy(scan_features(probe.scan_distance, probe.scan_colour)).transpose(1, 2)
    with torch.no_grad():
        first = policy.model(scans).clamp(-0.3, 0.3).double().numpy()
    assert np.allclose(alone[0], first[0], atol=1e-7) and not np.allclose(alone[1:], first[1:])
    for n, positions in ((10, [0, 4, 9]), (100, [0, 31, 32, 63, 99])):
        among = _drive(policy, steps, n, positions, probe, others)
        assert np.array_equal(among, np.repeat(alone[:, None], len(positions), 1)), n
    torch.set_num_threads(2)
    try:
        assert np.array_equal(_drive(policy, steps, 10, [3], probe, others)[:, 0], alone)
    finally:
        torch.set_num_threads(1)


def _final_poses(checkpoint, runs: int, slots: int | None, out, threads: int = 1) -> np.ndarray:
    policy = NetworkPolicy.from_checkpoint(checkpoint)
    episode = EpisodeConfig(task="fixed_goal", station="poly", max_steps=40)
    sizes = {} if slots is None else {"slots": slots}
    generate(GenerateConfig(episode, runs=runs, seed=5), out, policy=policy, policy_name="chunk",
             progress=False, threads=threads, **sizes)  # fmt: skip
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
    # As an evaluation drives it: every run a slot, two lanes on two threads (each lane's
    # policy a deep copy), the batch shrinking as runs end.
    ten = _final_poses(checkpoint, 10, None, tmp_path / "ten", threads=2)
    forty = _final_poses(checkpoint, 40, None, tmp_path / "forty", threads=2)
    assert np.array_equal(forty[:10], ten) and np.array_equal(ten[:6], every)


def test_the_onnx_export_blends_its_chunks_as_the_torch_policy(trained, tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from training.stages.onnx_policy import CHUNK_OUTPUT, OnnxPolicy, export_policy

    summary = export_policy(trained[1], tmp_path / "chunk.onnx")
    assert summary["output"] == CHUNK_OUTPUT and summary["chunk"] == str(K)
    exported = OnnxPolicy(summary["out"])
    assert exported.chunk == exported.history == K and exported.ensemble.decay == 0.01
    probe, others = _observations(6, seed=3), _observations(600, seed=4)
    network = NetworkPolicy.from_checkpoint(trained[1])
    torch_speeds = _drive(network, 6, 70, [0, 64, 69], probe, others)
    onnx_speeds = _drive(exported, 6, 70, [0, 64, 69], probe, others)
    assert np.abs(onnx_speeds - torch_speeds).max() <= 2e-5  # tests/test_onnx_policy.py's bound
    # The per-step graph: K commands per row, each clamped.
    feed = {"scan_distance": probe.scan_distance, "scan_colour": probe.scan_colour}
    chunks = exported.run(feed)
    assert chunks.shape == (6, K, 2) and np.abs(chunks).max() <= 0.3 + 1e-7


def test_the_commands_train_and_evaluate_a_chunk_network(dataset, tmp_path):
    from marxbot_cli.main import main

    run, evaluation = tmp_path / "run", tmp_path / "eval"
    assert main(["train", "--data", str(dataset.path), "--out", str(run), "--arch", "chunk",
                 "--chunk", str(K), "--max-epochs", "1", "--batch-size", "64",
                 "--no-progress"]) == 0  # fmt: skip
    assert load_checkpoint(run).model_config == ChunkNetConfig(chunk=K)
    assert main(["evaluate", "--model", str(run), "--out", str(evaluation), "--runs", "2",
                 "--no-demos", "--no-figures", "--threads", "1"]) == 0  # fmt: skip
