"""Tests of the marXbot Physics (marxbot_mj.world.physics): motion fidelity, contact with the
station, pose helpers and the pose validation.

Commands are rim speeds in m/s. Targets from the issue: 0.2 m/s on both wheels moves the robot
0.40 m +- 3 % in 2 s; +-0.075 m/s turns it 1.0 rad +- 3 % in 1 s in place; random commands
raise no MuJoCo warning and keep it flat; driving into the station stops it at the box face.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import wrap_angle, yaw_from_quat
from marxbot_mj.world.physics import Physics
from marxbot_mj.world.stations import station_distance

# Facing the station's parts, 0.085 m (the robot radius) from each face (docs/PAPER.md boxes).
ROBOT_RADIUS = 0.085


def _drive(physics: Physics, pose, command, seconds):
    """Set the pose, hold the command; returns per-substep poses (n, 3) and touches (n,)."""
    physics.set_robot_pose(*pose)
    physics.set_control(command)
    n = int(round(seconds / physics.timestep()))
    poses, touches = np.zeros((n, 3)), np.zeros(n, dtype=bool)
    for k in range(n):
        physics.step()
        poses[k], touches[k] = physics.robot_pose(), physics.touches_station()
    return poses, touches


def _warnings(physics: Physics) -> dict[str, int]:
    return {
        mujoco.mjtWarning(i).name: int(w.number)
        for i, w in enumerate(physics.data.warning)
        if w.number
    }


# --- motion fidelity -------------------------------------------------------------------------


@pytest.mark.parametrize("yaw", [0.0, 2.0, -2.5])
def test_straight_line(poly_physics, yaw):
    start = np.array([-2.0, -2.0, yaw])
    poses, _ = _drive(poly_physics, start, [0.2, 0.2], 2.0)
    moved = poses[-1, :2] - start[:2]
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    assert np.hypot(*moved) == pytest.approx(0.40, rel=0.03)
    assert moved @ heading == pytest.approx(0.40, rel=0.03)  # forward, not backwards
    assert abs(float(wrap_angle(poses[-1, 2] - yaw))) < 0.01  # straight
    np.testing.assert_allclose(poly_physics.wheel_speeds(), [0.2, 0.2], rtol=0.03)


def test_straight_line_backwards(poly_physics):
    poses, _ = _drive(poly_physics, (-2.0, 2.0, 0.0), [-0.2, -0.2], 2.0)
    assert poses[-1, 0] - (-2.0) == pytest.approx(-0.40, rel=0.03)
    assert abs(poses[-1, 1] - 2.0) < 0.005


@pytest.mark.parametrize(("command", "turn"), [([-0.075, 0.075], 1.0), ([0.075, -0.075], -1.0)])
def test_turn_in_place(poly_physics, command, turn):
    start = (2.0, -2.0, 0.3)
    poses, _ = _drive(poly_physics, start, command, 1.0)
    turned = float(wrap_angle(poses[-1, 2] - start[2]))
    assert turned == pytest.approx(turn, rel=0.03)  # positive = counter-clockwise = left
    assert np.hypot(poses[-1, 0] - start[0], poses[-1, 1] - start[1]) < 0.005  # in place
    np.testing.assert_allclose(poly_physics.wheel_speeds(), command, rtol=0.03)


def test_commands_are_clamped_to_max_wheel_speed(poly_physics):
    poses, _ = _drive(poly_physics, (-2.0, 2.0, 0.0), [1.0, 1.0], 1.0)
    np.testing.assert_allclose(poly_physics.wheel_speeds(), [0.3, 0.3], rtol=0.03)
    assert poses[-1, 0] - (-2.0) < 0.3 * 1.0 * 1.03


def test_random_commands_for_60_s(physics):
    """Noisy driving: no MuJoCo warning, the robot stays flat on the floor and finite."""
    rng = np.random.default_rng(3)
    physics.set_robot_pose(0.8, 0.3, 1.0)
    substeps = int(round(C.CONTROL_TIMESTEP / physics.timestep()))
    heights, tilts = [], []
    for _ in range(600):  # 60 s in 0.1 s commands, some beyond the range (clamped)
        physics.set_control(rng.uniform(-0.4, 0.4, 2))
        for _ in range(substeps):
            physics.step()
            heights.append(physics.robot_height())
            tilts.append(physics.robot_tilt())
        assert not _warnings(physics), _warnings(physics)
    assert np.all(np.isfinite(physics.data.qpos)) and np.all(np.isfinite(physics.data.qvel))
    assert max(map(abs, heights)) < 0.003
    assert max(tilts) < 0.03


# --- the station stops the robot --------------------------------------------------------------

# (start pose, axis that stops, expected stop coordinate): the box face +- the robot radius
INTO_STATION = {
    "back wall from the cavity": ((0.15, 0.0, math.pi), 0, -0.07 + ROBOT_RADIUS),
    "back wall from behind": ((-0.6, 0.0, 0.0), 0, -0.17 - ROBOT_RADIUS),
    "arm +y from outside": ((0.03, 0.5, -math.pi / 2), 1, 0.20 + ROBOT_RADIUS),
    "arm -y from outside": ((0.03, -0.5, math.pi / 2), 1, -0.20 - ROBOT_RADIUS),
    "arm +y tip from the front": ((0.6, 0.15, math.pi), 0, 0.23 + ROBOT_RADIUS),
}


@pytest.mark.parametrize("case", list(INTO_STATION))
def test_driving_into_the_station_stops_the_robot(poly_physics, case):
    start, axis, stop = INTO_STATION[case]
    poses, touches = _drive(poly_physics, start, [0.3, 0.3], 2.5)
    final = poses[-1]
    assert final[axis] == pytest.approx(stop, abs=0.003)  # at the face, not through it
    assert final[1 - axis] == pytest.approx(start[1 - axis], abs=0.003)  # not deflected
    assert abs(float(wrap_angle(final[2] - start[2]))) < 0.02
    assert abs(poly_physics.robot_height()) < 0.003  # not climbing
    assert poly_physics.robot_tilt() < 0.03
    # stopped: under 2 mm of motion in the last 0.5 s
    assert np.abs(poses[-50:, :2] - final[:2]).max() < 0.002
    assert not _warnings(poly_physics), _warnings(poly_physics)
    assert poly_physics.touches_station(), touches[-40:].astype(int)


@pytest.mark.parametrize("case", list(INTO_STATION))
def test_pressed_against_the_station_it_keeps_touching(poly_physics, case):
    """Pushed against a box by its motors, the robot is in contact at every substep: a task
    that samples touches_station() once per control step must not miss the contact."""
    start, _, _ = INTO_STATION[case]
    _, touches = _drive(poly_physics, start, [0.3, 0.3], 2.5)
    assert touches[-50:].all(), "contact chatters: " + "".join(map(str, touches[-40:].astype(int)))


def test_does_not_touch_the_station_far_away(poly_physics):
    for pose in ((1.5, 0.0, 0.0), (-1.0, 1.0, 2.0), (0.08, 0.0, math.pi)):  # last: in the cavity
        poly_physics.set_robot_pose(*pose)
        assert not poly_physics.touches_station()
        poly_physics.set_control([0.0, 0.0])
        poly_physics.step(10)
        assert not poly_physics.touches_station()


# --- pose helpers ----------------------------------------------------------------------------


def test_set_and_read_pose_round_trip(poly_physics):
    rng = np.random.default_rng(0)
    poses = rng.uniform([-3.9, -3.9, -10.0], [3.9, 3.9, 10.0], (60, 3))
    poses = poses[station_distance(poses[:, :2]) > C.ROBOT_RADIUS][:50]  # clear of the station
    for pose in poses:
        poly_physics.set_robot_pose(*pose)
        got = poly_physics.robot_pose()
        assert got.shape == (3,)
        np.testing.assert_allclose(got[:2], pose[:2], atol=1e-12)
        assert abs(float(wrap_angle(got[2] - pose[2]))) < 1e-9
        assert -math.pi <= got[2] <= math.pi
        assert abs(poly_physics.robot_height()) < 1e-3
        assert poly_physics.robot_tilt() < 1e-6


def test_set_pose_rests_the_robot(poly_physics):
    _drive(poly_physics, (-2.0, -2.0, 0.0), [0.3, -0.1], 0.5)
    poly_physics.set_robot_pose(-1.0, -1.0, 0.5)
    np.testing.assert_array_equal(poly_physics.wheel_speeds(), [0.0, 0.0])
    np.testing.assert_array_equal(poly_physics.data.qvel, 0.0)
    np.testing.assert_array_equal(poly_physics.data.ctrl, 0.0)
    # placed at its resting height: standing still for 1 s it neither drops nor drifts
    poses, _ = _drive(poly_physics, (-1.0, -1.0, 0.5), [0.0, 0.0], 1.0)
    np.testing.assert_allclose(poses[-1], [-1.0, -1.0, 0.5], atol=1e-3)
    assert abs(poly_physics.robot_height()) < 1e-3


def test_wheel_speeds_are_left_then_right(poly_physics):
    _drive(poly_physics, (-2.0, -2.0, 0.0), [0.1, 0.25], 1.0)
    np.testing.assert_allclose(poly_physics.wheel_speeds(), [0.1, 0.25], rtol=0.03)


def test_robot_tilt_reads_the_body_tilt(poly_physics):
    poly_physics.set_robot_pose(-2.0, -2.0, 0.0)
    q = poly_physics.named.data.qpos[C.ROOT_JOINT]
    tilt = 0.2
    q[3:7] = [math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0]  # roll about x
    poly_physics.forward()
    assert poly_physics.robot_tilt() == pytest.approx(tilt, abs=1e-9)


def test_yaw_from_quat_and_wrap_angle():
    yaws = np.linspace(-3.1, 3.1, 13)
    quats = np.stack([np.cos(yaws / 2), 0 * yaws, 0 * yaws, np.sin(yaws / 2)], axis=-1)
    np.testing.assert_allclose(yaw_from_quat(quats), yaws, atol=1e-12)
    np.testing.assert_allclose(
        wrap_angle([3 * math.pi / 2, -3 * math.pi / 2, 0.1]),
        [-math.pi / 2, math.pi / 2, 0.1],
        atol=1e-12,
    )
    assert -math.pi <= float(wrap_angle(math.pi)) < math.pi


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("pose", [(4.5, 0.0, 0.0), (0.0, -4.01, 0.0), (10.0, 10.0, 1.0)])
def test_pose_off_the_floor_is_refused(poly_physics, pose):
    poly_physics.set_robot_pose(1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"pose .*off the floor.*at most 4\.0 m"):
        poly_physics.set_robot_pose(*pose)
    np.testing.assert_allclose(poly_physics.robot_pose(), [1.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("pose", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, math.nan)])
def test_non_finite_pose_is_refused(poly_physics, pose):
    with pytest.raises(ValueError, match=r"pose must be finite"):
        poly_physics.set_robot_pose(*pose)


def test_unknown_station_is_refused():
    with pytest.raises(ValueError, match=r"unknown station 'rainbow'.*mono, poly"):
        Physics.load("rainbow")
