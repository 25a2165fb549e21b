"""Data, training loop, early stopping, resume, metrics, policy and benchmark, on tiny datasets."""

import hashlib
import json
import math
import os
import platform
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from marxbot_cli.main import main
from marxbot_mj.data.output import OutputError
from marxbot_mj.expert.law import clamp_keeping_curvature
from training.fit.config import RECIPES, TrainConfig
from training.fit.data import DataError, load_splits, write_synthetic_dataset
from training.fit.metrics import r2_original, r2_score, regression_metrics, velocities
from training.fit.step import (
    learning_rate,
    loss_function,
    near_goal_weights,
    train_step,
    with_pose_loss,
    with_sample_weights,
)
from training.fit.targets import TargetScale
from training.fit.train import TrainingError, train
from training.net.build import build_model
from training.net.checkpoint import CheckpointError, load_checkpoint, load_model
from training.net.config import NETWORKS, ModelConfig, PoseNetConfig
from training.net.scan_net import ScanNet
from training.stages.policy import NetworkPolicy
from training.studies import bench


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # Tiny batches: on a shared 2-core machine every 2-thread op can wait for a busy core, which
    # made these tests 10x slower under load. (test_models covers the 2-worker path.)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data"), runs=20, steps_per_run=16)


def _config(**changes) -> TrainConfig:
    """The paper's recipe, small: its losses are in m/s, which the mechanics tests read."""
    small = dict(
        model=ModelConfig("baseline"), recipe="paper", batch_size=64, max_epochs=3, patience=20
    )
    return TrainConfig(**{**small, **changes})


def _reads_schema_1(config: TrainConfig, *left_out: str) -> bool:
    """A config written in schema 1 (no 'schema', fields at their defaults left out: `left_out`
    and the model's newer ones) reads back as `config`."""
    old = {k: v for k, v in config.to_dict().items() if k not in (*left_out, "schema")}
    model = {k: v for k, v in old["model"].items() if k not in ("schema", "estimate_turns")}
    return TrainConfig.from_dict({**old, "model": model}) == config


def test_splits_hold_inputs_and_targets(dataset):
    splits = load_splits(dataset, goal=False)
    assert {k: len(v) for k, v in splits.items()} == {"train": 224, "validation": 48, "test": 48}
    train_split = splits["train"]
    assert train_split.scan.shape == (224, 180, 4) and train_split.scan.dtype == torch.float32
    assert train_split.goal is None and train_split.target.shape == (224, 2)
    steps = dataset.steps("train", ["scan_distance", "scan_colour", "applied_command"])
    # channels R, G, B, distance in scan index order
    np.testing.assert_array_equal(train_split.scan[..., 3].numpy(), steps["scan_distance"])
    rgb = steps["scan_colour"].astype(np.float32) / np.float32(255)  # uint8 -> [0, 1]
    np.testing.assert_array_equal(train_split.scan[..., :3].numpy(), rgb)
    np.testing.assert_array_equal(train_split.target.numpy(), steps["applied_command"])
    raw = load_splits(dataset, goal=True, target="expert_command")["train"]
    assert raw.goal.shape == (224, 4)
    torch.testing.assert_close(raw.goal[:, 2] ** 2 + raw.goal[:, 3] ** 2, torch.ones(224))
    assert (raw.target.abs() > 0.3).any() and not (train_split.target.abs() > 0.3 + 1e-6).any()


def test_batches_are_views_of_every_sample_once(dataset):
    split = load_splits(dataset, goal=False)["train"]
    seen = [t for _, _, t in split.batches(50, torch.Generator().manual_seed(0))]
    assert [len(t) for t in seen] == [50, 50, 50, 50, 24]
    order = torch.cat(seen)
    assert not torch.equal(order, split.target)  # shuffled ...
    assert sorted(map(tuple, order.tolist())) == sorted(map(tuple, split.target.tolist()))
    scan, _, _ = next(split.batches(8))
    assert scan.shape == (8, 4, 180)


def test_user_errors_name_the_problem(tmp_path, dataset):
    with pytest.raises(DataError, match="does not exist"):
        train(_config(), tmp_path / "missing", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a dataset"):
        train(_config(), tmp_path / "empty", tmp_path / "out")
    ring = write_synthetic_dataset(tmp_path / "ring", runs=8, steps_per_run=4, task="ring_goal")
    with pytest.raises(DataError, match="goal-conditioned"):
        load_splits(ring, goal=False)


def test_a_tiny_batch_overfits():
    torch.manual_seed(0)
    model = build_model(ModelConfig("maxpool"))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    scan, target = torch.rand(16, 4, 180), 0.3 * torch.rand(16, 2) - 0.15
    loss_fn = loss_function("mse")
    first = train_step(model, optimizer, loss_fn, scan, None, target)
    for _ in range(150):
        last = train_step(model, optimizer, loss_fn, scan, None, target)
    assert last < first / 100


def test_training_learns_and_writes_its_run_folder(tmp_path, dataset):
    out = tmp_path / "run"
    path = train(_config(max_epochs=8), dataset.path, out, progress=False, log=lambda _: None)
    assert path == out / "checkpoint.safetensors"
    info = load_checkpoint(path).info
    history = info["history"]
    assert len(history) == 8 and history[-1]["val_loss"] < history[0]["val_loss"] / 2
    assert info["dataset"]["identity"] == dataset.identity
    assert info["train"]["model"] == {
        "arch": "baseline",
        "dropout": 0.0,
        "goal_conditioned": False,
        "goal_join": "fc1",
        "scan_input": "distance",
        "colour_from": 0.0,
        "schema": 2,
    }
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["splits"]) == {"train", "validation", "test"}
    for quantity in ("linear_velocity", "angular_velocity", "left_wheel", "right_wheel"):
        assert set(metrics["splits"]["validation"][quantity]) == {"r2", "r2_original", "rmse"}
    assert metrics["splits"]["validation"]["angular_velocity"]["r2"] > 0.3  # it learned to turn
    assert json.loads((out / "config.json").read_text())["train"]["batch_size"] == 64
    for name in ("loss_curves", "scatter_validation", "scatter_test"):
        assert (out / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert "R²" in (out / "README.md").read_text()


def test_the_pose_network_learns_where_the_station_is(tmp_path):
    # The synthetic scans show the station as a blob at the robot's (bearing, range); the pose
    # loss teaches the network to locate it, and the command is learned through that estimate.
    ring = write_synthetic_dataset(tmp_path / "ring", runs=60, steps_per_run=16, task="ring_goal")
    model = PoseNetConfig("maxpool")
    config = _config(model=model, max_epochs=6, lr=3e-3)
    assert config.to_dict()["pose_weight"] == 100.0 and _reads_schema_1(_config(), "pose_weight")
    path = train(config, ring.path, tmp_path / "run", progress=False, log=lambda _: None)
    history = load_checkpoint(path).info["history"]
    errors = [h["val_station_position_error_m"] for h in history]
    val = load_splits(ring, goal=True, station=True)["validation"]
    spread = float((val.station[:, :2] - val.station[:, :2].mean(0)).norm(dim=1).median())
    assert errors[-1] < errors[0] / 2 and errors[-1] < spread / 3
    assert history[-1]["val_loss"] < history[0]["val_loss"]
    fit = load_checkpoint(path).info["control_fit"]  # the head refitted on the true poses
    assert fit["epochs"] == 30 and fit["expert"] == "aligning" and math.isfinite(fit["val_loss"])
    said = []

    def again(**changes):  # resume the finished run with some control settings changed
        changed = _config(model=model, max_epochs=6, lr=3e-3, **changes)
        train(changed, ring.path, tmp_path / "run", progress=False, log=said.append)
        return load_checkpoint(path).info["control_fit"]

    again()
    assert not any("fitting the control head" in line for line in said)  # done once
    assert again(control_epochs=2)["epochs"] == 2  # refitted as now asked
    with pytest.raises(CheckpointError, match="--control-epochs 0 cannot"):
        again(control_epochs=0)
    assert load_checkpoint(path).info["control_fit"]["epochs"] == 2  # and left untouched
    assert again(control_epochs=2, control_expert="recorded")["expert"] == "recorded"
    with pytest.raises(ValueError, match="control_expert"):
        _config(control_expert="oracle")
    written_before = _config(model=model).to_dict()  # in schema 1, before the option
    del written_before["control_expert"], written_before["schema"]
    assert TrainConfig.from_dict(written_before).control_expert == "recorded"  # what it did then
    loaded = load_model(load_checkpoint(path))  # outputs wheel speeds, as every checkpoint's
    scan, goal, _ = next(val.batches(8))
    assert loaded(scan, goal).shape == (8, 2)
    with pytest.raises(ValueError, match="pose_weight"):
        _config(pose_weight=-1.0)
    with pytest.raises(ValueError, match="control_epochs"):
        _config(control_epochs=-1)


def test_a_pose_network_learns_the_station_from_turned_scans(tmp_path, monkeypatch):
    # --turn-scans: each sample seen at a random heading, its estimate turned back; it must
    # still locate the station (a wrong turn back would teach it noise).
    ring = write_synthetic_dataset(tmp_path / "ring", runs=60, steps_per_run=16, task="ring_goal")
    model = PoseNetConfig("maxpool")
    config = _config(model=model, max_epochs=6, lr=3e-3, turn_scans=True, control_epochs=1)
    assert _reads_schema_1(_config(model=model), "turn_scans")
    seen, plain = [], ScanNet.training_output

    def spy(self, scan, goal, turns=None):
        seen.append(turns)
        return plain(self, scan, goal, turns)

    monkeypatch.setattr(ScanNet, "training_output", spy)
    path = train(config, ring.path, tmp_path / "run", progress=False, log=lambda _: None)
    info = load_checkpoint(path).info
    assert info["train"]["turn_scans"] is True
    assert all(t is not None for t in seen) and len(set(torch.cat(seen).tolist())) > 150
    errors = [h["val_station_position_error_m"] for h in info["history"]]
    val = load_splits(ring, goal=True, station=True)["validation"]
    spread = float((val.station[:, :2] - val.station[:, :2].mean(0)).norm(dim=1).median())
    assert errors[-1] < errors[0] / 2 and errors[-1] < spread / 3
    with pytest.raises(ValueError, match="--goal-join pose"):
        _config(turn_scans=True)
    # Resuming with the option flipped is refused, naming it, either way round.
    unturned = _config(model=model, max_epochs=1, lr=3e-3, control_epochs=1)
    train(unturned, ring.path, tmp_path / "unturned", progress=False, log=lambda _: None)
    for asked, folder in ((replace(unturned, turn_scans=True), "unturned"),
                          (replace(config, turn_scans=False), "run")):  # fmt: skip
        with pytest.raises(CheckpointError, match=r"other settings \(turn_scans\)"):
            train(asked, ring.path, tmp_path / folder, progress=False, log=lambda _: None)


def test_the_control_head_refits_to_commands_of_the_true_poses():
    from training.fit.control_fit import mlp_forward, refit_control
    from training.net.pose_net import robot_frame

    torch.manual_seed(0)
    model = build_model(PoseNetConfig("maxpool"))
    angle = torch.rand(512) * 6.28
    station = torch.stack([torch.randn(512), torch.randn(512), angle.cos(), angle.sin()], 1)
    goal = torch.cat([torch.randn(512, 2), torch.ones(512, 1), torch.zeros(512, 1)], 1)
    x = robot_frame(station, goal)
    z = torch.stack([x[:, 0] - 0.5 * x[:, 1], x[:, 1].tanh()], 1)  # a command of the poses

    def error() -> float:
        with torch.no_grad():
            return float(((mlp_forward([*model.control, model.fc3], x) - z) ** 2).mean())

    before, frozen = error(), model.fc1.weight.clone()
    refit_control(model, station, goal, z, epochs=20, seed=0)
    assert error() < min(0.05, before / 10)
    assert torch.equal(model.fc1.weight, frozen)  # perception untouched


def test_near_goal_commands_are_relabelled_afresh_and_far_ones_kept():
    from marxbot_mj.episode.rules import expert_config
    from marxbot_mj.expert.law import Expert
    from training.fit.control_fit import relabel_near_goal

    goal = np.array([[0.8, 0.0, 0.0], [0.8, 0.0, 0.0], [0.8, 0.0, 0.0]])
    # 40 cm away; stalled 5 mm beside the goal (facing it, no distance to go along the heading);
    # 3 cm behind it
    robot = np.array([[1.2, 0.3, 1.0], [0.8, 0.005, 0.0], [0.77, 0.0, 0.0]])
    recorded = np.full((3, 2), 0.123, np.float32)
    steady = relabel_near_goal(recorded, robot, goal, expert="steady", task="ring_goal")
    assert np.array_equal(steady[0], recorded[0])  # beyond 15 cm: the dataset's own
    fresh = Expert(expert_config("steady", "ring_goal"))
    fresh.reset(2)
    assert np.array_equal(steady[1:], fresh(robot[1:], goal[1:])[1].astype(np.float32))
    assert steady[2].sum() > 0  # behind the goal: forward to it
    # 'smooth' backs off from the stall beside the goal, even with no memory of the run
    smooth = relabel_near_goal(recorded, robot, goal, expert="smooth", task="ring_goal")
    assert smooth[1].sum() < 0 and not np.allclose(smooth[1], steady[1])


def test_early_stopping_restores_the_best_epochs_weights(tmp_path, dataset):
    config = _config(lr=1e-2, patience=2, max_epochs=40)
    path = train(config, dataset.path, tmp_path / "run", progress=False, log=lambda _: None)
    checkpoint = load_checkpoint(path)
    history, best = checkpoint.info["history"], checkpoint.info["best_epoch"]
    assert checkpoint.info["stopped"] == "early_stopping"
    assert len(history) == best + 2
    val = load_splits(dataset, goal=False, target=config.target)["validation"]
    scan, _, target = next(val.batches(len(val)))
    losses = {}
    for which in ("model", "last"):
        with torch.inference_mode():
            model = load_model(checkpoint, which=which)
            losses[which] = float(torch.nn.functional.mse_loss(model(scan), target))
    assert losses["model"] == pytest.approx(history[best - 1]["val_loss"], rel=1e-5)
    assert losses["last"] == pytest.approx(history[-1]["val_loss"], rel=1e-5)
    assert losses["model"] < losses["last"]


def test_resume_continues_exactly_where_it_stopped(tmp_path, dataset):
    config = _config(model=NETWORKS["maxpool+dropout"], max_epochs=4)
    straight = train(config, dataset.path, tmp_path / "a", progress=False, log=lambda _: None)
    train(
        _config(model=NETWORKS["maxpool+dropout"], max_epochs=2),
        dataset.path,
        tmp_path / "b",
        progress=False,
        log=lambda _: None,
    )
    resumed = train(config, dataset.path, tmp_path / "b", progress=False, log=lambda _: None)
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    assert [h["val_loss"] for h in a.info["history"]] == [h["val_loss"] for h in b.info["history"]]
    for key, value in a.last.items():
        assert torch.equal(value, b.last[key]), key


def test_new_runs_use_the_fused_adam_and_older_checkpoints_resume_with_their_own(
    tmp_path, dataset, monkeypatch
):
    config = _config(max_epochs=3)
    fresh = train(config, dataset.path, tmp_path / "new", progress=False, log=lambda _: None)
    assert load_checkpoint(fresh).optimizer["param_groups"][0]["fused"] is True

    # A run checkpointed before Adam was fused (its saved settings say so) goes on unfused,
    # exactly as it would have without the interruption.
    import training.fit.train as train_module

    def unfused(model, lr):
        return torch.optim.Adam(model.parameters(), lr=lr)

    with monkeypatch.context() as patch:
        patch.setattr(train_module, "adam", unfused)
        straight = train(config, dataset.path, tmp_path / "a", progress=False, log=lambda _: None)
        train(
            _config(max_epochs=1), dataset.path, tmp_path / "b", progress=False, log=lambda _: None
        )
    resumed = train(config, dataset.path, tmp_path / "b", progress=False, log=lambda _: None)
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    assert b.optimizer["param_groups"][0]["fused"] is None
    for key, value in a.last.items():
        assert torch.equal(value, b.last[key]), key


def test_a_rerun_of_a_finished_run_keeps_its_report_and_an_extended_one_rewrites_it(
    tmp_path, dataset
):
    out, said = tmp_path / "run", []
    train(_config(max_epochs=2), dataset.path, out, progress=False, log=said.append)
    first = (out / "metrics.json").read_text()
    sha = hashlib.sha256((out / "checkpoint.safetensors").read_bytes()).hexdigest()
    assert json.loads(first)["checkpoint_sha256"] == sha
    said.clear()
    train(_config(max_epochs=2), dataset.path, out, progress=False, log=said.append)
    assert any("metrics.json, README.md and figures are kept" in line for line in said)
    assert (out / "metrics.json").read_text() == first
    train(_config(max_epochs=3), dataset.path, out, progress=False, log=lambda _: None)
    extended = json.loads((out / "metrics.json").read_text())
    assert extended["epochs"] == 3 and extended["checkpoint_sha256"] != sha
    (out / "README.md").unlink()  # a report with a part missing is written again
    train(_config(max_epochs=3), dataset.path, out, progress=False, log=lambda _: None)
    assert "R²" in (out / "README.md").read_text()


def test_resume_refuses_another_architecture_or_dataset(tmp_path, dataset):
    out = tmp_path / "run"
    train(_config(max_epochs=1), dataset.path, out, progress=False, log=lambda _: None)
    with pytest.raises(CheckpointError, match="baseline network; this run asks for maxpool"):
        train(_config(model=ModelConfig("maxpool")), dataset.path, out, progress=False)
    other = write_synthetic_dataset(tmp_path / "other", runs=20, steps_per_run=16, seed=1)
    with pytest.raises(CheckpointError, match="identity"):
        train(_config(max_epochs=2), other.path, out, progress=False)
    with pytest.raises(CheckpointError, match="loss"):
        train(_config(max_epochs=2, loss="smooth_l1"), dataset.path, out, progress=False)


def _train_config(argv: list[str]) -> TrainConfig:
    from marxbot_cli.main import build_parser
    from marxbot_cli.options import build

    return build(TrainConfig, build_parser(["train"]).parse_args(["train", *argv]))


def test_command_line_arguments(tmp_path, dataset, capsys):
    common = ["--data", str(dataset.path), "--out", "x"]
    config = _train_config([*common, "--arch", "maxpool", "--dropout", "0.5", "--goal-conditioned"])
    assert config.model == NETWORKS["task2"] and config.loss == "mse" and config.seed == 0
    assert config.recipe == "ours" and config.batch_size == RECIPES["ours"]["batch_size"]
    paper = _train_config([*common, "--recipe", "paper"])
    assert (paper.batch_size, paper.max_epochs, paper.patience, paper.lr) == (16384, 500, 20, 1e-3)
    assert (paper.schedule, paper.normalise, paper.target) == ("constant", "none", "expert_command")
    assert _train_config([*common, "--recipe", "paper", "--batch-size", "512"]).batch_size == 512
    run = ["--arch", "maxpool", "--dropout", "0.5", "--loss", "smooth_l1", "--max-epochs", "1"]
    run += ["--batch-size", "128", "--no-progress", "--data", str(dataset.path)]
    run += ["--out", str(tmp_path / "run")]
    assert _train_config(run).model == NETWORKS["maxpool+dropout"]
    assert main(["train", *run]) == 0
    with pytest.raises(SystemExit):
        main(["train", *common, "--dropout", "1.5"])
    assert "argument --dropout: dropout must be a probability in [0, 1)" in capsys.readouterr().err


def test_near_goal_weighting_weighs_each_samples_command_error(tmp_path, dataset):
    prediction, target = torch.randn(6, 6), torch.randn(6, 6)
    weight = torch.tensor([[1.0], [4.0], [1.0], [4.0], [4.0], [1.0]])
    weighted = with_sample_weights(with_pose_loss(F.mse_loss, 2.0))
    got = weighted(prediction, torch.cat([target, weight], 1))
    command = ((prediction[:, :2] - target[:, :2]) ** 2 * weight).mean() / weight.mean()
    expected = command + 2.0 * F.mse_loss(prediction[:, 2:], target[:, 2:])
    assert torch.allclose(got, expected)  # the pose estimate's error is not weighed
    near = near_goal_weights(np.array([0.05, 0.0999, 0.1, 0.3]), 4.0)
    assert near.ravel().tolist() == [4.0, 4.0, 1.0, 1.0] and near.dtype == torch.float32
    assert _reads_schema_1(_config(), "near_goal_weight")
    config = _config(near_goal_weight=4.0, max_epochs=2)
    assert TrainConfig.from_dict(config.to_dict()) == config
    quiet = {"progress": False, "log": lambda _: None}
    path = train(config, dataset.path, tmp_path / "w", **quiet)
    plain = train(_config(max_epochs=2), dataset.path, tmp_path / "p", **quiet)
    a, b = (load_checkpoint(p).info["history"] for p in (path, plain))
    assert a[-1]["train_loss"] != b[-1]["train_loss"]  # the weights took part
    for bad in (0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="near_goal_weight"):
            _config(near_goal_weight=bad)
    with pytest.raises(ValueError, match="--near-goal-weight 1"):
        _config(near_goal_weight=2.0, loss="smooth_l1")


def test_train_config_is_validated():
    with pytest.raises(ValueError, match="loss"):
        TrainConfig(loss="l1")
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="device"):
        TrainConfig(device="tpu")
    for lr in (math.inf, math.nan, 0.0, -1e-3):
        with pytest.raises(ValueError, match="lr must be a finite number > 0"):
            TrainConfig(lr=lr)
    with pytest.raises(ValueError, match="warmup must be a fraction"):
        TrainConfig(warmup=1.0)
    with pytest.raises(ValueError, match="unknown recipe"):
        TrainConfig(recipe="chef")
    config = TrainConfig(model=NETWORKS["task2"], loss="smooth_l1", seed=3)
    assert TrainConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({**config.to_dict(), "epochs": 3})


def test_r2_and_the_originals_r2():
    target = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    assert r2_score(target, target) == 1.0
    assert r2_score(0.5 * target, target) == pytest.approx(0.75)  # 1 - 0.25 SS_tot / SS_tot
    assert r2_original(0.5 * target + 3, target) == pytest.approx(1.0)  # forgives a linear map
    assert r2_score(np.full(5, target.mean()), target) == 0.0
    v = velocities(np.array([[0.1, 0.2]]))
    assert v["linear_velocity"][0] == pytest.approx(0.15)
    assert v["angular_velocity"][0] == pytest.approx(0.1 / 0.15)
    wheels = np.random.default_rng(0).uniform(-0.3, 0.3, (100, 2))
    metrics = regression_metrics(wheels, wheels)
    assert all(m["r2"] == pytest.approx(1.0) and m["rmse"] == 0.0 for m in metrics.values())


def test_policy_drives_from_a_checkpoint(tmp_path):
    writer = write_synthetic_dataset(tmp_path / "ring", runs=20, steps_per_run=8, task="ring_goal")
    config = _config(model=NETWORKS["task2"], max_epochs=1)
    path = train(config, writer.path, tmp_path / "run", progress=False, log=lambda _: None)
    policy = NetworkPolicy.from_checkpoint(path)
    assert policy.is_goal_conditioned
    policy.reset(5)
    steps = writer.steps("test", ["scan_distance", "scan_colour", "goal_pose"])
    yaw = steps["goal_pose"][:5, 2]
    obs = SimpleNamespace(
        scan_distance=steps["scan_distance"][:5],
        scan_colour=steps["scan_colour"][:5],
        goal=np.stack([*steps["goal_pose"][:5, :2].T, np.cos(yaw), np.sin(yaw)], -1).astype(
            np.float32
        ),
    )
    speeds = policy(obs)
    assert speeds.shape == (5, 2) and speeds.dtype == np.float64
    assert np.all(np.abs(speeds) <= 0.30)
    model = load_model(path)
    colour = obs.scan_colour.astype(np.float32) / np.float32(255)  # channels R, G, B in [0, 1]
    scan = torch.from_numpy(np.concatenate([colour, obs.scan_distance[..., None]], -1))
    with torch.no_grad():
        wheels = model(scan.transpose(1, 2), torch.from_numpy(obs.goal)).double().numpy()
    assert config.target == "expert_command"  # the paper recipe's: clamped as the law's was
    np.testing.assert_allclose(speeds, clamp_keeping_curvature(wheels, 0.3), rtol=1e-6)


def test_a_network_that_learned_the_raw_law_is_clamped_keeping_the_curvature():
    class Fixed(torch.nn.Module):  # a "network" that always asks for the same wheel speeds
        config = ModelConfig("baseline")

        def forward(self, scan, goal=None):
            return torch.tensor([[1.0, 0.4], [0.1, -0.2]])

    obs = SimpleNamespace(
        scan_distance=np.full((2, 180), 1.5, np.float32),
        scan_colour=np.zeros((2, 180, 3), np.uint8),
        goal=None,
    )
    raw = NetworkPolicy(Fixed(), info={"train": {"target": "expert_command"}})(obs)
    np.testing.assert_allclose(raw, [[0.3, 0.12], [0.1, -0.2]])  # one scale: same curvature
    clamped = NetworkPolicy(Fixed(), info={"train": {"target": "expert_command_clamped"}})(obs)
    np.testing.assert_allclose(clamped, [[0.3, 0.3], [0.1, -0.2]], rtol=1e-6)  # per wheel


def test_benchmark_reports_rate_and_ratio(tmp_path):
    result = bench.bench_train(
        tmp_path / "b.json",
        networks=["baseline"],
        batch_size=128,
        steps=1,
        warmup=0,
        matmul_size=128,
        min_samples=128,
        log=lambda _: None,
    )
    assert result["baseline"]["samples_per_s"] > 0 and 0 < result["baseline"]["flops_ratio"] < 2
    assert result["matmul_flops_per_s"] > 0
    written = json.loads((tmp_path / "b.json").read_text())
    assert written["batch_size"] == 128
    # the CPU named (model and architecture): the two VMs here differ 2x in rate
    assert platform.machine() in written["machine"]["cpu"]
    assert written["machine"]["cores"] == os.cpu_count()


def test_our_recipe_trains_in_a_standardised_scale_and_saves_wheel_speeds(tmp_path, dataset):
    config = TrainConfig(model=ModelConfig("baseline"), batch_size=32, max_epochs=3)
    assert config.normalise == "velocities" and config.schedule == "cosine"
    path = train(config, dataset.path, tmp_path / "run", progress=False, log=lambda _: None)
    checkpoint = load_checkpoint(path)
    scale = TargetScale("velocities", state=checkpoint.info["target_scale"])
    val = load_splits(dataset, goal=False)["validation"]
    scan, _, target = next(val.batches(len(val)))
    with torch.inference_mode():
        wheels = load_model(checkpoint)(scan)  # the saved network outputs m/s
        z = scale.to_z(wheels)
    loss = float(torch.nn.functional.mse_loss(z, scale.to_z(target)))
    best = checkpoint.info["best_epoch"]
    assert loss == pytest.approx(checkpoint.info["history"][best - 1]["val_loss"], rel=1e-4)
    assert checkpoint.info["history"][-1]["lr"] < 0.1 * config.lr  # the cosine came down


def test_a_target_scale_folds_and_unfolds_exactly():
    target = torch.rand(500, 2) * 0.6 - 0.3
    for kind in ("none", "velocities"):
        scale = TargetScale(kind, target)
        torch.testing.assert_close(scale.to_wheels(scale.to_z(target)), target)
        if kind != "none":
            z = scale.to_z(target).double()
            assert z.mean(0).abs().max() < 1e-6 and (z.std(0) - 1).abs().max() < 1e-6
        model = build_model(ModelConfig("baseline")).eval()
        scan = torch.rand(4, 4, 180)
        with torch.inference_mode():
            out = model(scan)
            folded = build_model(ModelConfig("baseline")).eval()
            folded.load_state_dict(scale.folded(model.state_dict()))
            torch.testing.assert_close(folded(scan), scale.to_wheels(out), rtol=1e-4, atol=1e-6)
            back = build_model(ModelConfig("baseline")).eval()
            back.load_state_dict(scale.unfolded(scale.folded(model.state_dict())))
            torch.testing.assert_close(back(scan), out, rtol=1e-4, atol=1e-5)


def test_the_learning_rate_warms_up_then_follows_its_schedule():
    cosine = TrainConfig(lr=1e-3, schedule="cosine", warmup=0.1)
    rates = [learning_rate(cosine, step, 100) for step in range(101)]
    assert rates[0] < 1e-5 and rates[5] == pytest.approx(5e-4) and rates[10] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(rates[10:], rates[11:], strict=False))
    assert rates[100] == pytest.approx(0.0, abs=1e-12)
    constant = TrainConfig(recipe="paper")
    assert {learning_rate(constant, step, 100) for step in range(100)} == {1e-3}


def test_an_epoch_of_few_steps_is_warned_about(tmp_path, dataset):
    said = []
    train(_config(batch_size=16384, max_epochs=1), dataset.path, tmp_path / "r", log=said.append)
    assert any("only 1 optimiser steps" in line and "--batch-size" in line for line in said)


def test_a_non_finite_loss_stops_training_naming_the_epoch(tmp_path, dataset, monkeypatch):
    import training.fit.train as loop

    calls = []

    def diverging(*args):
        calls.append(1)
        return math.inf if len(calls) > 5 else loop_step(*args)

    loop_step = loop.train_step
    monkeypatch.setattr(loop, "train_step", diverging)
    out = tmp_path / "run"
    with pytest.raises(TrainingError, match=r"loss became inf at epoch 2, batch 2 of 4.*too high"):
        train(_config(max_epochs=5), dataset.path, out, progress=False, log=lambda _: None)
    assert len(load_checkpoint(out).info["history"]) == 1  # the finished epoch is kept


def test_train_refuses_a_folder_of_someone_elses_files(tmp_path, dataset):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "README.md").write_text("my notes")
    with pytest.raises(OutputError, match=r"holds files that `marxbot-mj train` did not write"):
        train(_config(max_epochs=1), dataset.path, out, progress=False)
    assert (out / "README.md").read_text() == "my notes" and len(list(out.iterdir())) == 1
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        train(_config(max_epochs=1), dataset.path, tmp_path / "file", progress=False)
    ours = tmp_path / "ours"
    train(_config(max_epochs=1), dataset.path, ours, progress=False, log=lambda _: None)
    train(_config(max_epochs=2), dataset.path, ours, progress=False, log=lambda _: None)  # resumes
    assert len(load_checkpoint(ours).info["history"]) == 2


def test_training_on_several_datasets_aggregates_them(tmp_path, dataset):
    other = write_synthetic_dataset(tmp_path / "other", runs=10, steps_per_run=16, seed=2)
    splits = load_splits([dataset, other], goal=False)
    assert len(splits["train"]) == 224 + 112
    path = train(
        _config(max_epochs=1), [dataset.path, other.path], tmp_path / "r", progress=False,
        log=lambda _: None,
    )  # fmt: skip
    assert len(load_checkpoint(path).info["dataset"]["paths"]) == 2


@pytest.mark.parametrize(
    "option, value, replacement",
    [
        ("loss", "asinh", "--loss mse"),
        ("normalise", "wheels", "--normalise velocities"),
        ("target", "applied_command", "--target expert_command_clamped"),
    ],
)
def test_removed_option_values_are_refused_naming_what_replaced_them(option, value, replacement):
    with pytest.raises(ValueError, match=f"{option} '{value}' was removed: .*{replacement}"):
        TrainConfig(**{option: value})
    with pytest.raises(ValueError, match="goal_join 'every' was removed: .*--goal-join fc1"):
        ModelConfig("maxpool", goal_conditioned=True, goal_join="every")


def test_oracle_sees_the_goal_and_the_station_in_the_robot_frame(tmp_path):
    from training.studies.oracle import oracle_fit, relative_poses

    # At (1, 0) facing +y, the origin (goal and station) lies 1 m to the left, turned -90°.
    poses = relative_poses(np.array([[1.0, 0.0, np.pi / 2]]), np.array([[0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(poses[0], [0, 1, 0, -1, 0, 1, 0, -1], atol=1e-7)
    write_synthetic_dataset(tmp_path / "data", runs=20, steps_per_run=8)
    result = oracle_fit(tmp_path / "data", epochs=1)
    assert np.isfinite(result["validation"]["r2_linear"])
    assert sum(b["samples"] for b in result["by_distance"].values()) > 0


def test_driving_from_true_poses_docks_with_the_experts_law_and_not_standing_still():
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.expert.law import Expert
    from training.studies.oracle import drive_from_true_poses

    episode = EpisodeConfig(station="poly")
    expert = Expert(episode.expert_config)
    expert.reset(6)
    follows = drive_from_true_poses(lambda r, g: expert(r, g)[1], episode, runs=6, seed=3)
    stands = drive_from_true_poses(lambda r, g: np.zeros((len(r), 2)), episode, runs=6, seed=3)
    assert follows["success_docking"] == 1.0 and follows["final_position_error_m_median"] < 0.002
    assert stands["success_docking"] == 0.0 and stands["final_position_error_m_median"] > 0.1
    # Seeing the station 5 cm off (per axis, per run), the expert's law docks at the wrong place.
    misled = drive_from_true_poses(
        lambda r, g: expert(r, g)[1], episode, runs=6, seed=3, station_error=(0.05, 0.0)
    )
    assert misled["success_docking"] < 0.5 and misled["final_position_error_m_median"] > 0.02
    assert misled["station_error_sigma_m"] == 0.05


def test_a_station_seen_turned_puts_the_robot_turned_about_the_station():
    from training.studies.oracle import misperceived

    pose = np.array([[0.3, -0.7, 1.1], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(misperceived(pose, np.zeros((2, 3))), pose, atol=1e-6)
    # The station seen turned +10° in the robot frame: the robot seems turned -10° about it.
    seen = misperceived(pose[1:], np.array([[0.0, 0.0, np.radians(10)]]))
    turn = np.radians(-10)
    np.testing.assert_allclose(seen[0], [np.cos(turn), np.sin(turn), turn], atol=1e-6)
