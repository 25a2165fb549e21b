"""The paper's networks: sizes, circular padding, and the CPU path against the reference modules."""

import copy
import math

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from training.net import cpu_conv, pose_net
from training.net import scan_net as models
from training.net.build import build_model, forward_macs, parameter_count, training_flops
from training.net.config import NETWORKS, ModelConfig, PoseNetConfig

CONFIGS = NETWORKS  # the presets' networks


def _scan(batch: int, seed: int = 0) -> torch.Tensor:
    """(B, 4, 180) scans with long constant stretches, as real scans have (pool-window ties)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, 180, 4, generator=g)
    x[:, 100:150] = x[:, 100:101]
    x[:, :20] = 0.5
    return x.transpose(1, 2)  # a channels-last view, as training.fit.data hands out


@pytest.mark.parametrize(
    "name, count",
    [
        ("baseline", 209_306),
        ("baseline+dropout", 209_306),
        ("maxpool", 263_530),
        ("maxpool+dropout", 263_530),
        ("task2", 264_042),
        # fc3 -> a 4-number pose (128 x 4 + 4), then the control MLP 8 -> 256 -> 256 -> 128 -> 2
        ("task2@pose", 263_530 - 258 + 516 + 2304 + 65_792 + 32_896 + 258),
    ],
)
def test_parameter_counts_match_the_paper(name, count):
    # The original: baseline ~209 k, max pooling ~264 k (+ 4 x 128 goal weights in Task 2).
    assert parameter_count(build_model(CONFIGS[name])) == count


@pytest.mark.parametrize("name", list(CONFIGS))
def test_shapes(name):
    config = CONFIGS[name]
    model = build_model(config).eval()
    goal = torch.zeros(3, 4) if config.goal_conditioned else None
    assert model(_scan(3), goal).shape == (3, 2)
    channels, length = model.feature_shape
    assert channels * length == 1440  # the paper's fc1 input
    assert model.features(_scan(3)).shape == (3, channels, length)


def test_the_pose_network_turns_the_goal_into_the_robot_frame_with_its_station_estimate():
    # The station 1 m to the robot's left, turned -90° (the robot at (1, 0) facing +y): a goal
    # at the station's origin lies there too, and one 2 m along the station's x axis, facing
    # the robot's way, lies 1 m to its right. The estimate's heading is normalised.
    station = torch.tensor([[0.0, 1.0, 0.0, -2.0]])
    goals = torch.tensor([[0.0, 0.0, 1.0, 0.0], [2.0, 0.0, 0.0, 1.0]])
    out = pose_net.robot_frame(station.expand(2, 4), goals)
    expected = [[0, 1, 0, -1, 0, 1, 0, -1], [0, -1, 1, 0, 0, 1, 0, -1]]
    torch.testing.assert_close(out, torch.tensor(expected, dtype=torch.float32), atol=1e-6, rtol=0)
    model = build_model(CONFIGS["task2@pose"]).eval()
    scan, goal = _scan(3), torch.randn(3, 4)
    with torch.no_grad():
        speeds, estimate = model.forward_parts(scan, goal)
        both = model.training_output(scan, goal)
    assert estimate.shape == (3, 4) and torch.equal(both, torch.cat([speeds, estimate], 1))
    assert build_model(CONFIGS["task2"]).eval().forward_parts(scan, goal)[1] is None


def test_goal_input_is_required_exactly_when_goal_conditioned():
    with pytest.raises(ValueError, match="needs a goal"):
        build_model(NETWORKS["task2"])(_scan(2))
    with pytest.raises(ValueError, match="takes no goal"):
        build_model(NETWORKS["baseline"])(_scan(2), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="scan must be"):
        build_model(NETWORKS["baseline"])(torch.zeros(2, 180, 4))


@pytest.mark.parametrize(
    "bad",
    [
        {"arch": "resnet"},
        {"dropout": 1.0},
        {"dropout": -0.1},
        {"goal_conditioned": 1},
        {"goal_join": "fc2"},
        {"goal_join": "station"},
        {"scan_input": "log"},
    ],
)
def test_model_config_is_validated(bad):
    with pytest.raises(ValueError):
        ModelConfig(**bad)


def test_model_config_round_trips_and_refuses_unknown_keys():
    config = NETWORKS["task2"]
    assert ModelConfig.from_dict(config.to_dict()) == config
    assert config.to_dict()["schema"] == 2 and config.to_dict()["scan_input"] == "distance"
    schema_1 = {"arch": "maxpool", "dropout": 0.5, "goal_conditioned": True, "goal_join": "fc1"}
    assert ModelConfig.from_dict(schema_1) == config  # left out: the fields at their defaults
    with pytest.raises(ValueError, match="schema 3, by another version of marxbot-mj"):
        ModelConfig.from_dict({**config.to_dict(), "schema": 3})
    inverse = ModelConfig("maxpool", scan_input="inverse")
    assert ModelConfig.from_dict(inverse.to_dict()) == inverse and inverse.name == "maxpool+inverse"
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({**config.to_dict(), "width": 3})


@pytest.mark.parametrize("arch, stride", [("baseline", 4), ("maxpool", 12)])
@pytest.mark.parametrize("fast", [False, True])
def test_rotating_the_scan_by_the_total_stride_rotates_the_features_by_one(arch, stride, fast):
    config = ModelConfig(arch)
    assert models.total_stride(config) == stride
    model = build_model(config).eval()
    with torch.no_grad():
        model.norm.running_mean.uniform_(0, 1)
        model.norm.running_var.uniform_(0.5, 2)
    scan = torch.rand(4, 4, 180, generator=torch.Generator().manual_seed(1))

    def features(x):
        if not fast:
            return model.features(x)
        channels, length = model.feature_shape
        flat = cpu_conv.fast_features(model, x.transpose(1, 2).contiguous().transpose(1, 2))
        return flat.view(-1, length, channels).transpose(1, 2)

    with torch.no_grad():
        base, turned = features(scan), features(torch.roll(scan, stride, dims=-1))
        off = features(torch.roll(scan, 1, dims=-1))
    torch.testing.assert_close(turned, torch.roll(base, 1, dims=-1), rtol=1e-5, atol=1e-6)
    # a shift that is not a multiple of the stride is not a rotation of the features
    assert not torch.allclose(off, torch.roll(base, 1, dims=-1), atol=1e-3)


def _pair(name: str) -> tuple[torch.nn.Module, torch.nn.Module]:
    torch.manual_seed(0)
    fast = build_model(CONFIGS[name])
    with torch.no_grad():  # non-trivial BatchNorm affine, so its folding into conv1 is tested
        fast.norm.weight.uniform_(0.5, 2.0)
        fast.norm.bias.uniform_(-1.0, 1.0)
    reference = copy.deepcopy(fast)
    reference.use_fast_path = False
    return fast, reference


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cpu_path_computes_what_the_reference_modules_compute(name, mode, dtype, monkeypatch):
    """In float32 as trained; in float64 too, where the gradients must agree to rounding: in
    float32 the BatchNorm's gradients are sums that cancel to ~1e-3 of their terms, so the two
    paths' summation orders (which depend on the CPU's GEMM kernels) differ there by up to ~1 %."""
    monkeypatch.setattr(cpu_conv, "CHUNK", 48)  # several chunks, an uneven last one, two workers
    fast, reference = (model.to(dtype) for model in _pair(name))
    scan = _scan(130).to(dtype)
    goal = torch.randn(130, 4, dtype=dtype) if CONFIGS[name].goal_conditioned else None
    target = torch.randn(130, 2, dtype=dtype)
    for model in (fast, reference):
        model.train(mode == "train")
        torch.manual_seed(5)  # the same dropout masks
        torch.nn.functional.mse_loss(model(scan, goal), target).backward()
    for model in (fast, reference):
        model.train(mode == "train")
    torch.manual_seed(6)
    out_fast = fast(scan, goal)
    torch.manual_seed(6)
    out_reference = reference(scan, goal)
    tolerance = (
        {"rtol": 1e-4, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-9, "atol": 1e-12}
    )
    torch.testing.assert_close(out_fast, out_reference, **tolerance)
    if dtype == torch.float32:  # the gradients: float64 below
        return
    before_pool = ("norm.", "convs.0.", "convs.1.") if fast.pool else ()
    for (key, p), q in zip(fast.named_parameters(), reference.parameters(), strict=True):
        if key.startswith(before_pool):
            # Values in a pool window that are equal, or equal to the last bit, can round
            # differently in the two implementations, so either may get the gradient: compare
            # against the largest.
            assert (p.grad - q.grad).abs().max() <= 1e-9 * q.grad.abs().max(), key
        else:
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-9, atol=1e-12, msg=key)
    for key, buffer in fast.state_dict().items():  # BatchNorm running statistics
        torch.testing.assert_close(
            buffer, reference.state_dict()[key], rtol=1e-9, atol=1e-12, msg=key
        )


@pytest.mark.parametrize("chunk", [256, 48])  # one chunk; several, an uneven last, two workers
def test_cpu_path_runs_under_inference_mode(chunk, monkeypatch):
    monkeypatch.setattr(cpu_conv, "CHUNK", chunk)
    fast, reference = _pair("maxpool")
    fast.eval()
    reference.eval()
    with torch.inference_mode():
        torch.testing.assert_close(fast(_scan(130)), reference(_scan(130)), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", ["baseline", "task2", "task2@pose"])
def test_flop_count_agrees_with_torch_flop_counter(name):
    config = CONFIGS[name]
    model = build_model(config)
    model.use_fast_path = False
    goal = torch.zeros(8, 4) if config.goal_conditioned else None
    with FlopCounterMode(display=False) as counter:
        model(_scan(8), goal).sum().backward()
    # torch counts conv1's input gradient too (for the BatchNorm parameters); the CPU path gets
    # those from conv1's weight gradient instead, so training_flops leaves it out.
    conv1 = 2 * forward_macs(config)["conv1"]
    assert counter.get_total_flops() == 8 * (training_flops(config) + conv1)


@pytest.mark.parametrize("fast", [False, True])
def test_the_inverse_range_input_is_the_distance_network_fed_one_over_the_distance(fast):
    torch.manual_seed(0)
    inverse = build_model(ModelConfig("maxpool", scan_input="inverse")).eval()
    plain = build_model(ModelConfig("maxpool")).eval()
    plain.load_state_dict(inverse.state_dict())
    for model in (inverse, plain):
        model.use_fast_path = fast
    scan = _scan(8) + 0.1  # distances from 0.1 m
    inverted = scan.clone()
    inverted[:, 3] = 1 / scan[:, 3]
    with torch.no_grad():
        torch.testing.assert_close(inverse(scan), plain(inverted))
        assert not torch.allclose(inverse(scan), plain(scan))


@pytest.mark.parametrize("fast", [False, True])
def test_colour_from_fades_the_colours_of_near_hits_out(fast):
    config = ModelConfig("maxpool", scan_input="inverse", colour_from=0.5)
    assert config.name == "maxpool+inverse+colour0.5"
    assert ModelConfig.from_dict(config.to_dict()) == config
    torch.manual_seed(0)
    gated = build_model(config).eval()
    plain = build_model(ModelConfig("maxpool", scan_input="inverse")).eval()
    plain.load_state_dict(gated.state_dict())
    for model in (gated, plain):
        model.use_fast_path = fast
    scan = _scan(8)
    scan[:, 3] = torch.linspace(0.1, 1.5, 180)  # hits from 10 cm to the scanner's range
    faded = scan.clone()
    weight = ((scan[:, 3] - 0.5) / 0.25).clamp(0, 1)  # none below 0.5 m, all from 0.75 m
    faded[:, :3] *= weight[:, None]
    assert weight[:, :52].eq(0).all() and weight[:, 84:].eq(1).all()
    with torch.no_grad():
        torch.testing.assert_close(gated(scan), plain(faded))
        assert not torch.allclose(gated(scan), plain(scan))
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="colour_from"):
            ModelConfig("maxpool", colour_from=bad)


@pytest.mark.parametrize("turn", [1, 7, 90, 179])
def test_a_turned_scan_is_the_turned_robots_and_its_station_pose_turns_back(turn):
    # Training's turned scans (--turn-scans) are real scans: the robot turned `turn` rays
    # counter-clockwise sees the station exactly so, and turn_back undoes the turn in the
    # station's pose.
    from marxbot_mj.world.scanner import Scanner
    from marxbot_mj.world.scene import build_static_model
    from training.fit.data import station_in_robot_frame

    scanner, step = Scanner(build_static_model("poly")), 2 * math.pi / models.SCAN_SIZE
    poses = np.array([[0.7, 0.3, 2.0], [-0.4, -0.9, -1.0]])
    turned = poses + [0.0, 0.0, turn * step]
    heights = np.zeros(2)
    (distance, colour), (distance_t, colour_t) = (scanner.scan(p, heights) for p in (poses, turned))
    assert (distance < 1.5).any(axis=1).all()  # both see the station
    turns = torch.full((2,), turn)

    def as_input(colour, distance):  # (2, 4, 180): R, G, B, distance
        return torch.from_numpy(
            np.concatenate([colour.astype(np.float64), distance[:, :, None]], 2)
        ).mT

    torch.testing.assert_close(
        pose_net.roll_scans(as_input(colour, distance), turns), as_input(colour_t, distance_t)
    )
    station, station_t = (torch.from_numpy(station_in_robot_frame(p)) for p in (poses, turned))
    torch.testing.assert_close(pose_net.turn_back(station_t, turns), station, atol=1e-6, rtol=0)


def test_a_pose_network_given_turns_sees_turned_scans_and_answers_in_the_unturned_frame():
    model = build_model(CONFIGS["task2@pose"]).eval()
    scan, goal, turns = _scan(3), torch.randn(3, 4), torch.tensor([0, 5, 120])
    with torch.no_grad():
        _, plain = model.forward_parts(pose_net.roll_scans(scan, turns), goal)
        speeds, estimate = model.forward_parts(scan, goal, turns)
        speeds_back, _ = model.forward_parts(scan, goal, torch.zeros(3, dtype=torch.long))
    torch.testing.assert_close(estimate, pose_net.turn_back(plain, turns))
    assert torch.equal(speeds_back, model.forward_parts(scan, goal)[0])
    assert not torch.allclose(speeds, speeds_back)
    with pytest.raises(ValueError, match="estimates the station's pose"):
        build_model(CONFIGS["maxpool"]).forward_parts(scan, None, turns)


def test_estimate_turns_averages_the_estimates_of_quarter_turned_scans_when_driving():
    config = PoseNetConfig("maxpool", estimate_turns=4)
    assert config.name.endswith("+turns4") and config.to_dict()["estimate_turns"] == 4
    model = build_model(config).eval()
    single = build_model(CONFIGS["task2@pose"]).eval()
    single.load_state_dict(model.state_dict())
    scan, goal = _scan(3), torch.randn(3, 4)
    with torch.no_grad():
        each = [single.estimate(scan, torch.full((3,), turn)) for turn in (0, 45, 90, 135)]
        speeds, estimate = model.forward_parts(scan, goal)
        torch.testing.assert_close(estimate, torch.stack(each).mean(0))
        h = pose_net.robot_frame(estimate, goal)  # the head drives on the mean estimate
        for layer in model.control:
            h = torch.relu(layer(h))
        torch.testing.assert_close(speeds, model.fc3(h))
        model.train()  # training sees each scan once, as given
        torch.testing.assert_close(model.estimate(scan), single.train().estimate(scan))
    with pytest.raises(ValueError, match="one per scan"):
        model.estimate(scan, torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="whole rays"):
        model.estimate(scan, torch.full((3,), 1.5))
    assert not hasattr(build_model(CONFIGS["maxpool"]), "estimate")  # the paper's: no pose
    for bad in (0, 7, 181, 2.0):
        with pytest.raises(ValueError, match="estimate_turns"):
            PoseNetConfig("maxpool", estimate_turns=bad)
    with pytest.raises(ValueError, match="--goal-join pose"):  # the options of the other class
        ModelConfig.from_options({"arch": "maxpool", "estimate_turns": 4})
    with pytest.raises(ValueError, match="is a PoseNetConfig"):
        ModelConfig("maxpool", goal_conditioned=True, goal_join="pose")
    pose = ModelConfig.from_options({"arch": "maxpool", "goal_conditioned": True,
                                     "goal_join": "pose", "estimate_turns": 4})  # fmt: skip
    assert pose == PoseNetConfig("maxpool", estimate_turns=4)
    assert ModelConfig.from_dict(pose.to_dict()) == pose
