"""Closed-loop metrics on constructed trajectories."""

import math

import numpy as np
import pytest

from marxbot_mj.data.dataset import RUN_KEYS, STEP_KEYS, Dataset
from marxbot_mj.data.writer import DatasetWriter
from marxbot_mj.metrics.closed_loop import closed_loop_metrics
from marxbot_mj.metrics.scores import command_scores, r2_score, scores_by_band, squared_correlation
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import BOXES

GOAL = np.array(C.FIXED_GOAL)


def _straight_run(start_x: float, end_x: float, steps: int, contact_from: int | None = None):
    """A robot driving along y = 0 facing the station (yaw pi) from start_x to end_x."""
    x = np.linspace(start_x, end_x, steps + 1)
    poses = np.column_stack([x, np.zeros_like(x), np.full_like(x, math.pi)])
    run = {k: np.zeros((steps, *shape), dtype=dtype) for k, (shape, dtype, _) in STEP_KEYS.items()}
    run["robot_pose"] = poses[:-1]
    run["goal_pose"] = np.tile(GOAL, (steps, 1))
    run["position_error"] = np.abs(poses[:-1, 0] - GOAL[0]).astype(np.float32)
    run["goal_reached"] = run["position_error"] < C.GOAL_POSITION_TOLERANCE
    run["scan_distance"][:] = C.SCAN_RANGE
    speed = (start_x - end_x) / (steps * C.CONTROL_TIMESTEP)
    run["applied_command"][:] = speed
    run["expert_command_clamped"][:] = speed
    if contact_from is not None:
        run["station_contact"][contact_from:] = True
    reached = bool(run["goal_reached"].any())
    info = {
        "length": steps,
        "seed": 0,
        "initial_pose": poses[0],
        "goal_pose": GOAL,
        "final_pose": poses[-1],
        "reached": reached,
        "steps_to_goal": int(np.argmax(run["goal_reached"])) if reached else -1,
        "split": 0,
    }
    return run, info


def _write(path, runs):
    writer = DatasetWriter(path, {"config": {"station": "mono"}})
    steps = {k: np.concatenate([r[k] for r, _ in runs]) for k in STEP_KEYS}
    meta = {k: np.array([info[k] for _, info in runs]) for k in [*RUN_KEYS, "length"]}
    writer.append(steps, meta)
    return Dataset.open(path)


@pytest.fixture()
def constructed(tmp_path):
    runs = [
        _straight_run(1.0, GOAL[0], 40),  # reaches the goal exactly at its last step
        _straight_run(1.0, GOAL[0] + 0.015, 40),  # stops 1.5 cm short
        _straight_run(0.6, BOXES[2][1] + C.ROBOT_RADIUS, 30, contact_from=20),  # hits the wall
    ]
    return _write(tmp_path / "runs", runs)


def test_success_and_final_errors(constructed):
    m = closed_loop_metrics(constructed)
    assert m["runs"] == 3
    assert m["success_strict"] == pytest.approx(1 / 3)
    assert m["success_docking"] == pytest.approx(2 / 3)  # 1.5 cm is within the 2 cm tolerance
    assert m["final_position_error_m"]["median"] == pytest.approx(0.015, abs=1e-9)
    assert m["final_heading_error_rad"]["median"] == pytest.approx(0.0, abs=1e-9)
    assert m["station_contact_fraction"] == pytest.approx(1 / 3)
    by_tolerance = m["success_by_tolerance"]
    assert list(by_tolerance) == ["1 mm, 0.5°", "2 mm, 1°", "5 mm, 2°", "10 mm, 5°", "20 mm, 5°"]
    assert by_tolerance["1 mm, 0.5°"] == m["success_strict"]
    assert by_tolerance["10 mm, 5°"] == pytest.approx(1 / 3)  # 1.5 cm short is out
    assert by_tolerance["20 mm, 5°"] == m["success_docking"]


def test_path_length_against_a_reference(constructed, tmp_path):
    m = closed_loop_metrics(constructed, reference=constructed)
    assert m["path_length_vs_reference"]["median"] == pytest.approx(1.0)
    assert m["path_length_m"]["median"] == pytest.approx(1.0 - GOAL[0] - 0.015)


def test_reference_from_other_starts_is_refused(constructed, tmp_path):
    other = _write(tmp_path / "other", [_straight_run(1.2, GOAL[0], 10)] * 3)
    with pytest.raises(ValueError, match="start their runs from different poses"):
        closed_loop_metrics(constructed, reference=other)


def test_r2_is_the_coefficient_of_determination_not_the_correlation():
    target = np.linspace(-1, 1, 101)
    prediction = 2 * target + 0.5  # perfectly correlated, badly scaled
    assert squared_correlation(prediction, target) == pytest.approx(1.0)
    assert r2_score(prediction, target) < 0
    assert r2_score(target, target) == pytest.approx(1.0)


def test_command_scores_use_physical_velocities():
    rng = np.random.default_rng(0)
    target = rng.uniform(-0.3, 0.3, (500, 2))
    swapped = target[:, ::-1]  # same linear velocity, opposite angular velocity
    scores = command_scores(swapped, target)
    assert scores["r2_linear"] == pytest.approx(1.0)
    assert scores["r2_angular"] < -1.0


def test_commands_are_scored_by_distance_to_the_goal():
    rng = np.random.default_rng(0)
    target = rng.normal(0, 0.1, (400, 2)).clip(-0.29, 0.29)
    target[[150, 250, 350]] = [[0.3, 0.1], [-0.3, 0.2], [0.1, 0.3]]  # a wheel at the clamp
    distance = np.repeat([0.01, 0.05, 0.3, 1.0], 100)
    prediction = target.copy()
    prediction[:100] += 0.01  # off by 1 cm/s on both wheels near the goal only
    blank = np.zeros(400, bool)
    blank[-10:] = True
    bands = scores_by_band(prediction, target, distance, blank=blank)
    assert list(bands) == [
        "0-0.02 m",
        "0.02-0.1 m",
        "0.1-0.5 m",
        "0.5-inf m",
        "nothing within 1.5 m",
        "a wheel at the clamp",
    ]
    assert [b["samples"] for b in bands.values()] == [100, 100, 100, 100, 10, 3]
    # all of the linear-speed error is near the goal, none where a wheel is at the clamp
    shares = [b["linear_error_share"] for b in bands.values()]
    assert shares == pytest.approx([1, 0, 0, 0, 0, 0])
    near, far = bands["0-0.02 m"], bands["0.5-inf m"]
    assert near["rmse_linear"] == pytest.approx(0.01) and near["rmse_angular"] == pytest.approx(0)
    assert near["r2_linear"] < 1 and far["r2_linear"] == far["r2_angular"] == 1.0
    assert near["target_std_linear"] == pytest.approx(np.std(target[:100].mean(1)))
    assert near["gain_linear"] == pytest.approx(1.0) and far["gain_angular"] == pytest.approx(1.0)
    halved = scores_by_band(target / 2, target, distance)["0.1-0.5 m"]  # gives half the command
    assert halved["gain_linear"] == pytest.approx(0.5) and halved["gain_angular"] == pytest.approx(
        0.5
    )
    assert halved["r2_linear"] < 1


def test_final_pose_in_the_goal_frame(constructed, tmp_path):
    frame = closed_loop_metrics(constructed)["final_pose_in_goal_frame"]
    assert frame["runs"] == 2  # the third run ends at the back wall, not docked
    assert frame["along_m"]["median"] == pytest.approx(-0.0075)  # 0 and 1.5 cm short
    assert frame["past_fraction"] == 0.0 and frame["beside_m"]["median"] == pytest.approx(0.0)
    assert frame["within_strict_along"] == 0.5 and frame["within_strict_beside"] == 1.0
    # A run that stops 2 mm past the goal, 3 mm beside its axis, turned 1 degree.
    run, info = _straight_run(1.0, GOAL[0] - 0.002, 40)  # 2 mm past the goal
    info["final_pose"] = info["final_pose"] + np.array([0.0, 0.003, math.radians(1.0)])
    frame = closed_loop_metrics(_write(tmp_path / "beside", [(run, info)]))[
        "final_pose_in_goal_frame"
    ]
    assert frame["along_m"]["median"] == pytest.approx(0.002)
    assert frame["past_fraction"] == 1.0
    assert frame["beside_m"]["median"] == pytest.approx(0.003)
    assert frame["turned_rad"]["median"] == pytest.approx(math.radians(1.0))
    assert frame["within_strict_along"] == frame["within_strict_beside"] == 0.0
