"""The released controllers exported to ONNX (training.stages.onnx_policy, docs/ONNX.md): the
graph on real scans against the torch network, the closed-loop verdicts through `evaluate`, and
the refusal of files that are not our policies."""

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from marxbot_mj.data.dataset import Dataset  # noqa: E402
from marxbot_mj.episode.rules import EpisodeConfig  # noqa: E402
from marxbot_mj.expert.law import clamp_keeping_curvature  # noqa: E402
from marxbot_mj.runner.generate import GenerateConfig, generate  # noqa: E402
from marxbot_mj.world.geometry import docked, goal_reached, pose_errors  # noqa: E402
from marxbot_mj.world.scanner import colour_to_float  # noqa: E402
from training.fit.data import goal_features, scan_features  # noqa: E402
from training.stages.config import EvaluateConfig  # noqa: E402
from training.stages.evaluate import evaluate  # noqa: E402
from training.stages.onnx_policy import OnnxPolicy, OnnxPolicyError, export_policy  # noqa: E402
from training.stages.policy import NetworkPolicy  # noqa: E402

# task1-poly-robust: a network with the lost-returns repair in its input (--repair-gaps 3).
MODELS = {"task1-poly": "fixed_goal", "task2-poly": "ring_goal", "task1-poly-robust": "fixed_goal"}
SCANS = 1000
# float32 networks: the two runtimes sum the same products in other orders (onnxruntime's MLAS
# kernels against torch's oneDNN/MKL ones), so outputs of about 0.3 m/s differ by float32 ulps
# (3e-8 each) grown through ~10 layers; measured on real scans 3.3e-7 m/s (task 1) and 5.1e-6
# m/s (task 2: the station's estimated pose, composed with the goal, feeds a control MLP that
# amplifies it). 2e-5 m/s leaves room for other CPUs' kernels and is 1/15000 of the wheel
# speed limit: 2 µm of travel per 0.1 s step.
MAX_DIFFERENCE = 2e-5


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("onnx")
    return {name: export_policy(f"models/{name}", root / f"{name}.onnx")["out"] for name in MODELS}


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """At least SCANS real observations per task: expert runs at the poly station."""
    root = tmp_path_factory.mktemp("scans")
    out = {}
    for task in set(MODELS.values()):
        config = GenerateConfig(EpisodeConfig(task=task, station="poly"), runs=14, seed=3)
        generate(config, root / task, progress=False)
        steps = Dataset.open(root / task).steps(keys=["scan_distance", "scan_colour", "goal_pose"])
        assert len(steps["scan_distance"]) >= SCANS
        out[task] = SimpleNamespace(
            scan_distance=steps["scan_distance"][:SCANS],
            scan_colour=steps["scan_colour"][:SCANS],
            goal=goal_features(steps["goal_pose"][:SCANS]),
        )
    return out


@pytest.mark.parametrize("name", list(MODELS))
def test_onnx_matches_torch_on_real_scans(name, exported, scans):
    obs = scans[MODELS[name]]
    torch_speeds = NetworkPolicy.from_checkpoint(f"models/{name}")(obs)
    policy = OnnxPolicy(exported[name])
    onnx_speeds = policy(obs)
    assert onnx_speeds.shape == (SCANS, 2) and onnx_speeds.dtype == np.float64
    difference = np.abs(onnx_speeds - torch_speeds).max()
    print(f"{name}: max |torch - onnxruntime| = {difference:.3g} m/s over {SCANS} scans")
    assert difference <= MAX_DIFFERENCE
    assert np.abs(onnx_speeds).max() <= 0.3 + 1e-7
    # Scans with 5 % of their rays lost (read as the no-hit): what the repair fills in.
    rng = np.random.default_rng(0)
    lost = rng.uniform(size=obs.scan_distance.shape) < 0.05
    holed = SimpleNamespace(
        scan_distance=np.where(lost, np.float32(1.5), obs.scan_distance),
        scan_colour=np.where(lost[..., None], np.uint8(128), obs.scan_colour),
        goal=obs.goal,
    )
    holed_torch = NetworkPolicy.from_checkpoint(f"models/{name}")(holed)
    assert np.abs(policy(holed) - holed_torch).max() <= MAX_DIFFERENCE
    # The dynamic batch: the graph on any batch size gives the chunked result's rows.
    feed = {"scan_distance": obs.scan_distance, "scan_colour": obs.scan_colour, "goal": obs.goal}
    for rows in (slice(0, 1), slice(5, 8), slice(0, SCANS)):
        part = policy.run({k: v[rows] for k, v in feed.items()})
        assert np.abs(part - torch_speeds[rows]).max() <= MAX_DIFFERENCE
    # `active`: the other rows stay 0, as NetworkPolicy leaves them.
    active = np.arange(SCANS) % 3 == 0
    masked = policy(SimpleNamespace(**vars(obs), active=active))
    assert np.array_equal(masked[active], onnx_speeds[active]) and not masked[~active].any()


def test_the_metadata_carries_what_evaluate_reads(exported):
    for name, task in MODELS.items():
        policy, network = (
            OnnxPolicy(exported[name]),
            NetworkPolicy.from_checkpoint(f"models/{name}"),
        )
        assert policy.info == network.info
        assert policy.info["dataset"]["task"] == policy.metadata["task"] == task
        assert policy.metadata["station"] == policy.metadata["trained_on_station"] == "poly"
        assert policy.is_goal_conditioned == network.is_goal_conditioned == (task == "ring_goal")
        assert policy.keeps_curvature == network.keeps_curvature
        assert len(policy.digest) == 12


def test_the_graph_transform_and_clamp_are_the_project_functions():
    """The graph's torch forms against scan_features and clamp_keeping_curvature."""
    import torch

    rng = np.random.default_rng(0)
    colour = rng.integers(0, 256, (50, 180, 3), dtype=np.uint8)
    distance = rng.uniform(0, 3, (50, 180)).astype(np.float32)
    ours = torch.cat(
        [torch.from_numpy(colour).to(torch.float32) / 255.0, torch.from_numpy(distance)[..., None]],
        -1,
    )
    assert np.array_equal(ours.numpy(), scan_features(distance, colour))
    assert np.array_equal(ours[..., :3].numpy(), colour_to_float(colour))
    # The curvature clamp: export a tiny stand-in whose 'network' outputs its goal input x 3.
    from training.stages import onnx_policy

    class Stub(torch.nn.Module):
        config = SimpleNamespace(estimates_pose=False)

        def forward(self, scan, goal):
            return goal[:, :2] * 3

    stub = SimpleNamespace(model=Stub(), keeps_curvature=True)
    graph = onnx_policy._graph_module(stub)
    wheels = rng.uniform(-0.5, 0.5, (200, 4)).astype(np.float32)
    scan = torch.from_numpy(distance[:1]).expand(200, -1)
    out = graph(scan, torch.from_numpy(colour[:1]).expand(200, -1, -1), torch.from_numpy(wheels))
    expected = clamp_keeping_curvature(wheels[:, :2].astype(np.float64) * 3, 0.3)
    assert np.array_equal(out.numpy(), clamp_keeping_curvature(
        (torch.from_numpy(wheels[:, :2]) * 3).double().numpy(), 0.3))  # fmt: skip
    assert np.abs(out.numpy() - expected).max() < 1e-6


def _verdicts(learned: Dataset) -> np.ndarray:
    position, heading = pose_errors(learned.runs["final_pose"], learned.runs["goal_pose"])
    return np.stack([docked(position, heading), goal_reached(position, heading)], 1)


@pytest.mark.parametrize("name", list(MODELS))
def test_closed_loop_verdicts_are_the_torch_ones(name, exported, tmp_path):
    config = EvaluateConfig(runs=6, seed=11, demos=False, rerun=False, figures=False)
    torch_metrics = evaluate(f"models/{name}", tmp_path / "torch", config, threads=1)
    onnx_metrics = evaluate(exported[name], tmp_path / "onnx", config, threads=1)
    a, b = Dataset.open(tmp_path / "torch/learned"), Dataset.open(tmp_path / "onnx/learned")
    assert np.array_equal(a.runs["initial_pose"], b.runs["initial_pose"])
    assert np.array_equal(_verdicts(a), _verdicts(b))  # docking, strict: per run
    for key in ("success_docking", "success_strict"):
        assert onnx_metrics["learned"][key] == torch_metrics["learned"][key]
    assert onnx_metrics["task"] == torch_metrics["task"] == MODELS[name]
    assert onnx_metrics["trained_on_station"] == torch_metrics["trained_on_station"]
    assert onnx_metrics["checkpoint"].endswith(".onnx")


def test_files_that_are_not_our_policies_are_refused(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    text = tmp_path / "notes.onnx"
    text.write_text("not a model\n")
    with pytest.raises(OnnxPolicyError, match="is not an ONNX file"):
        OnnxPolicy(text)
    value = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    result = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [value], [result])
    plain = tmp_path / "plain.onnx"
    onnx.save(helper.make_model(graph), str(plain))
    with pytest.raises(OnnxPolicyError, match="not a marxbot-mj policy"):
        OnnxPolicy(plain)
    with pytest.raises(OnnxPolicyError, match="no ONNX policy"):
        OnnxPolicy(tmp_path / "missing.onnx")
    config = EvaluateConfig(runs=2, demos=False, rerun=False, figures=False)
    with pytest.raises(OnnxPolicyError):
        evaluate(plain, tmp_path / "eval", config)


def test_the_cli_exports_and_refuses(tmp_path, capsys):
    from marxbot_cli.main import main

    out = tmp_path / "t1.onnx"
    assert main(["export-policy", "models/task1-poly", "--out", str(out)]) == 0
    assert "fixed_goal at poly" in capsys.readouterr().out
    assert OnnxPolicy(out).metadata["task"] == "fixed_goal"
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00\x01garbage")
    assert main(["evaluate", "--model", str(bad), "--out", str(tmp_path / "e"), "--runs", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "is not an ONNX file" in err
    assert main(["export-policy", "models/task1-poly", "--out", str(tmp_path / "x.pt")]) == 2


def _latency_tool():
    import docquote

    return docquote.tool("onnx_latency")


def test_the_latency_quoted_is_its_committed_record():
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    record = json.loads((root / "docs/onnx/latency.json").read_text())
    text = (root / "docs/ONNX.md").read_text()
    assert {"command", "commit", "cpu", "date", "models"} <= set(record)
    assert record["command"] in text and record["commit"] in text and record["date"][:10] in text
    assert f"`{record['cpu']}`" in text
    tool = _latency_tool()
    assert tool.cost_table(record) in text and tool.latency_table(record) in text
    low, high = tool.speedup(record)
    assert f"onnxruntime is about {low:.0f}–{high:.0f}× faster" in " ".join(text.split())
    assert set(record["models"]) == set(tool.released())  # every released controller
    done = subprocess.run(
        [sys.executable, str(root / "tools/onnx_latency.py"), "--help"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0 and "usage:" in done.stdout, done.stderr


def test_each_card_gives_its_cost_and_latency_from_the_record():
    """Every released controller's card has the cost section the record makes for it (the
    expert-level and robustness issues ask each card for its latency, parameters and FLOPs)."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    record = json.loads((root / "docs/onnx/latency.json").read_text())
    tool = _latency_tool()
    for name in tool.released():
        card = (root / "models" / name / "README.md").read_text()
        assert tool.card_section(record, name) in card, name
