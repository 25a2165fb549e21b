"""Tests of the dm_control tasks (marxbot_mj.episode.environment): dm_env conformance, specs,
episode ends,
the expert reaching the goal, rewards, reset and goal distributions, seeding and bad input."""

from __future__ import annotations

import math
import unittest

import dm_env
import numpy as np
import pytest
from dm_env import specs, test_utils

import marxbot_mj
from marxbot_mj.episode import environment as tasks

GOAL = (0.3898, 0.0, math.pi)  # docs/PAPER.md, Task 1
POSITION_TOLERANCE, HEADING_TOLERANCE = 1e-3, math.radians(0.5)
BOXES = ((-0.17, 0.23, 0.10, 0.20), (-0.17, 0.23, -0.20, -0.10), (-0.17, -0.07, -0.10, 0.10))
ROBOT_RADIUS = 0.085
OBSERVATIONS = {
    "scan_distance": ((180,), np.float32),
    "scan_colour": ((180, 3), np.uint8),
    "goal": ((4,), np.float32),
    "privileged_robot_pose": ((3,), np.float64),
}


def _station_clearance(x, y):
    """Distance from the robot's rim to the nearest box (negative: overlapping)."""
    gaps = []
    for x0, x1, y0, y1 in BOXES:
        dx, dy = max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)
        gaps.append(math.hypot(dx, dy))
    return min(gaps) - ROBOT_RADIUS


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _at_goal(pose, goal):
    return (
        math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < POSITION_TOLERANCE
        and abs(_wrap(pose[2] - goal[2])) < HEADING_TOLERANCE
    )


@pytest.fixture(scope="module")
def fixed_env():
    return tasks.load("fixed_goal", station="poly", seed=0)


@pytest.fixture(scope="module")
def ring_env():
    return tasks.load("ring_goal", station="mono", seed=0)


# --- dm_env's conformance suite, on both tasks and both stations ------------------------------


class _Conformance(test_utils.EnvironmentTestMixin):
    task = station = ""

    def make_object_under_test(self):
        return tasks.load(self.task, station=self.station, seed=11)

    def make_action_sequence(self):
        # Long enough to pass the 200-step limit, so the end-of-episode contract is checked.
        rng = np.random.default_rng(0)
        for _ in range(205):
            yield rng.uniform(-0.3, 0.3, 2)


class TestConformanceFixedGoalMono(_Conformance, unittest.TestCase):
    task, station = "fixed_goal", "mono"


class TestConformanceFixedGoalPoly(_Conformance, unittest.TestCase):
    task, station = "fixed_goal", "poly"


class TestConformanceRingGoalMono(_Conformance, unittest.TestCase):
    task, station = "ring_goal", "mono"


class TestConformanceRingGoalPoly(_Conformance, unittest.TestCase):
    task, station = "ring_goal", "poly"


# --- specs and observations ------------------------------------------------------------------


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
@pytest.mark.parametrize("station", ["mono", "poly"])
def test_specs(task, station):
    env = tasks.load(task, station=station)
    action = env.action_spec()
    assert isinstance(action, specs.BoundedArray)
    assert action.shape == (2,) and action.dtype == np.float64
    np.testing.assert_array_equal(action.minimum, -0.30)
    np.testing.assert_array_equal(action.maximum, 0.30)
    observation = env.observation_spec()
    assert set(observation) == set(OBSERVATIONS)
    for key, (shape, dtype) in OBSERVATIONS.items():
        assert observation[key].shape == shape and observation[key].dtype == dtype, key
    assert env.control_timestep() == pytest.approx(0.1)


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
def test_observations_over_an_episode(task):
    env = tasks.load(task, station="poly", seed=3)
    spec = env.observation_spec()
    rng = np.random.default_rng(1)
    timestep, steps = env.reset(), 0
    while True:
        for key, value in timestep.observation.items():
            spec[key].validate(value)  # shape and dtype
            assert value.shape == OBSERVATIONS[key][0] and value.dtype == OBSERVATIONS[key][1]
            assert np.all(np.isfinite(value)), key
        obs = timestep.observation
        assert np.all((obs["scan_distance"] > 0) & (obs["scan_distance"] <= 1.5))
        if timestep.last():
            break
        timestep = env.step(rng.uniform(-0.3, 0.3, 2))
        steps += 1
        assert timestep.reward is not None and 0.0 <= timestep.reward <= 1.0
    assert steps <= 200


def test_observation_matches_physics(fixed_env):
    timestep = fixed_env.reset()
    physics = fixed_env.physics
    distance, colour = physics.scan()
    np.testing.assert_array_equal(timestep.observation["scan_distance"], distance)
    np.testing.assert_array_equal(timestep.observation["scan_colour"], colour)
    np.testing.assert_array_equal(
        timestep.observation["privileged_robot_pose"], physics.robot_pose()
    )


def test_control_step_is_0_1_s(fixed_env):
    fixed_env.reset()
    start = fixed_env.physics.time()
    for k in range(1, 4):
        fixed_env.step(np.zeros(2))
        assert fixed_env.physics.time() - start == pytest.approx(0.1 * k, abs=1e-9)


def test_the_action_drives_the_robot_in_rim_speeds(fixed_env):
    fixed_env.reset()
    fixed_env.physics.set_robot_pose(-2.0, 2.0, 0.0)
    for _ in range(20):  # 2 s
        timestep = fixed_env.step([0.2, 0.2])
    pose = timestep.observation["privileged_robot_pose"]
    assert pose[0] - (-2.0) == pytest.approx(0.40, rel=0.03)
    fixed_env.physics.set_robot_pose(-2.0, 2.0, 0.0)
    for _ in range(10):  # 1 s
        timestep = fixed_env.step([-0.075, 0.075])
    assert timestep.observation["privileged_robot_pose"][2] == pytest.approx(1.0, rel=0.03)


def test_out_of_range_actions_are_clipped(fixed_env):
    fixed_env.reset()
    fixed_env.physics.set_robot_pose(-2.0, 2.0, 0.0)
    for _ in range(10):
        fixed_env.step([5.0, 5.0])
    np.testing.assert_allclose(fixed_env.physics.wheel_speeds(), [0.3, 0.3], rtol=0.03)


# --- episode ends ----------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
def test_time_limit_ends_the_episode_at_200_steps(task):
    env = tasks.load(task, station="mono", seed=5)
    timestep, steps = env.reset(), 0
    while not timestep.last():
        timestep = env.step(np.zeros(2))  # standing still never reaches the goal
        steps += 1
        if not timestep.last():
            assert timestep.discount == 1.0 and timestep.step_type == dm_env.StepType.MID
    assert steps == 200
    assert timestep.discount == 1.0  # a time limit, not a terminal state
    assert env.physics.time() == pytest.approx(20.0, abs=1e-6)
    assert env.step(np.zeros(2)).first()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_expert_reaches_the_goal_and_the_episode_ends_10_steps_later(seed):
    env = tasks.load("fixed_goal", station="poly", seed=seed)
    timestep, step, first_at_goal = env.reset(), 0, None
    while not timestep.last():
        timestep = env.step(env.task.expert_action(env.physics))
        step += 1
        if first_at_goal is None and _at_goal(timestep.observation["privileged_robot_pose"], GOAL):
            first_at_goal = step
    assert first_at_goal is not None, "the expert never reached the goal"
    # the command given at the goal, then 10 more (marxbot_mj.episode.rules, as the datasets record)
    assert step == first_at_goal + 11
    assert timestep.discount == 0.0
    assert timestep.reward > 0.9


def test_expert_action_is_a_valid_action(fixed_env):
    fixed_env.reset()
    action = fixed_env.task.expert_action(fixed_env.physics)
    fixed_env.action_spec().validate(np.asarray(action, dtype=np.float64))


# --- reward ----------------------------------------------------------------------------------


def test_reward_is_in_0_1_and_larger_near_the_goal(fixed_env):
    fixed_env.reset()
    physics, task = fixed_env.physics, fixed_env.task
    rewards = []
    for offset in (0.0, 0.01, 0.05, 0.2, 0.5, 1.0):  # backing away from the goal along +x
        physics.set_robot_pose(GOAL[0] + offset, 0.0, GOAL[2])
        rewards.append(task.get_reward(physics))
    assert rewards[0] == pytest.approx(1.0, abs=1e-6)
    assert all(0.0 <= r <= 1.0 for r in rewards)
    assert all(a > b for a, b in zip(rewards, rewards[1:], strict=False))
    turned = []
    for heading_error in (0.0, 0.5, 1.5, 3.0):
        physics.set_robot_pose(GOAL[0], 0.0, GOAL[2] + heading_error)
        turned.append(task.get_reward(physics))
    assert all(a > b for a, b in zip(turned, turned[1:], strict=False))
    assert turned[-1] >= 0.0


# --- resets and goals ------------------------------------------------------------------------


def test_reset_poses_lie_in_the_disc_and_clear_the_station(fixed_env):
    bearings, radii = [], []
    for _ in range(300):
        timestep = fixed_env.reset()
        pose = timestep.observation["privileged_robot_pose"]
        offset = pose[:2] - np.array(GOAL[:2])
        radii.append(np.hypot(*offset))
        bearings.append(math.atan2(offset[1], offset[0]))
        assert radii[-1] <= 1.8 + 1e-9
        assert _station_clearance(*pose[:2]) >= 0.01 - 1e-9, pose
        assert -math.pi <= pose[2] <= math.pi
        assert abs(fixed_env.physics.robot_height()) < 1e-3  # on the floor, at rest
        assert not fixed_env.physics.touches_station()
        np.testing.assert_allclose(
            timestep.observation["goal"], [0.3898, 0.0, -1.0, 0.0], atol=1e-6
        )
    radii = np.asarray(radii)
    # uniform over the disc (area): about a quarter within half the radius, some near the rim
    assert 0.12 < np.mean(radii < 0.9) < 0.35
    assert radii.max() > 1.7
    assert np.histogram(bearings, bins=4, range=(-math.pi, math.pi))[0].min() > 40


def test_ring_goals_and_their_reset_poses(ring_env):
    goals = []
    for _ in range(600):
        timestep = ring_env.reset()
        goal_obs = timestep.observation["goal"]
        task_goal = ring_env.task.goal
        np.testing.assert_allclose(
            goal_obs,
            [task_goal[0], task_goal[1], math.cos(task_goal[2]), math.sin(task_goal[2])],
            atol=1e-6,
        )  # (x, y, cos, sin)
        assert goal_obs[2] ** 2 + goal_obs[3] ** 2 == pytest.approx(1.0, abs=1e-6)
        radius = float(np.hypot(goal_obs[0], goal_obs[1]))
        assert 0.5422 - 1e-6 <= radius <= 1.0844 + 1e-6
        pose = timestep.observation["privileged_robot_pose"]
        assert np.hypot(*(pose[:2] - task_goal[:2])) <= 1.8 + 1e-9
        assert _station_clearance(*pose[:2]) >= 0.01 - 1e-9
        goals.append(goal_obs)
    goals = np.asarray(goals, dtype=np.float64)
    assert len(np.unique(goals[:, 0])) == len(goals)  # a new goal every episode
    radii = np.hypot(goals[:, 0], goals[:, 1])
    assert radii.min() < 0.6 and radii.max() > 1.03  # spans the ring
    # uniform over the ring's area: r^2 uniform, so this is U(0, 1) with mean 0.5 (sd 0.012)
    area_fraction = (radii**2 - 0.5422**2) / (1.0844**2 - 0.5422**2)
    assert abs(area_fraction.mean() - 0.5) < 0.035
    bearings = np.arctan2(goals[:, 1], goals[:, 0])
    headings = np.arctan2(goals[:, 3], goals[:, 2])
    for angles in (bearings, headings):
        assert np.histogram(angles, bins=4, range=(-math.pi, math.pi))[0].min() > 110


# --- seeding ---------------------------------------------------------------------------------


def _episode(env, steps=15):
    actions = np.random.default_rng(9).uniform(-0.3, 0.3, (steps, 2))
    observations = [env.reset().observation]
    observations += [env.step(a).observation for a in actions]
    return observations


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
def test_same_seed_same_episodes(task):
    first = tasks.load(task, station="poly", seed=42, wheel_noise=0.02)
    second = tasks.load(task, station="poly", seed=42, wheel_noise=0.02)
    for _ in range(2):  # the second episodes too
        for a, b in zip(_episode(first), _episode(second), strict=True):
            for key in OBSERVATIONS:
                np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
def test_different_seeds_differ(task):
    a = tasks.load(task, station="poly", seed=1).reset().observation
    b = tasks.load(task, station="poly", seed=2).reset().observation
    assert not np.array_equal(a["privileged_robot_pose"], b["privileged_robot_pose"])
    if task == "ring_goal":
        assert not np.array_equal(a["goal"], b["goal"])


def test_episodes_of_one_env_differ(fixed_env):
    a = fixed_env.reset().observation["privileged_robot_pose"]
    b = fixed_env.reset().observation["privileged_robot_pose"]
    assert not np.array_equal(a, b)


def test_package_level_load():
    assert marxbot_mj.TASKS == ("fixed_goal", "ring_goal")
    env = marxbot_mj.load("ring_goal", station="poly", seed=0)
    assert isinstance(env, dm_env.Environment)


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task": "fixd_goal"}, r"unknown task 'fixd_goal'.*fixed_goal, ring_goal"),
        ({"station": "rainbow"}, r"unknown station 'rainbow'.*mono, poly"),
        ({"colour": "red"}, r"unknown option.*'colour'.*wheel_noise"),
        ({"wheel_noise": 1.5}, r"wheel_noise must be a number in \[0, 1\), got 1\.5"),
        ({"wheel_noise": -0.1}, r"wheel_noise must be a number in \[0, 1\)"),
        ({"wheel_noise": math.nan}, r"wheel_noise must be a number in \[0, 1\)"),
        ({"wheel_noise": "0.02"}, r"wheel_noise must be a number in \[0, 1\), got '0.02'"),
        ({"seed": -1}, r"seed must be a non-negative integer or None, got -1"),
        ({"seed": 1.5}, r"seed must be a non-negative integer"),
        ({"seed": "3"}, r"seed must be a non-negative integer"),
    ],
    ids=[
        "task",
        "station",
        "option",
        "noise-above-1",
        "noise-negative",
        "noise-nan",
        "noise-string",
        "seed-negative",
        "seed-float",
        "seed-string",
    ],
)
def test_bad_load_arguments(kwargs, message):
    kwargs = {"task": "fixed_goal", **kwargs}
    task = kwargs.pop("task")
    with pytest.raises(ValueError, match=message):
        tasks.load(task, **kwargs)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"action must have shape \(2,\).*got \(3,\)"),
        (np.zeros((2, 1)), r"action must have shape \(2,\)"),
        (np.float64(0.1), r"action must have shape \(2,\)"),
        (np.array([0.1, math.nan]), r"action must be finite"),
        (np.array([math.inf, 0.0]), r"action must be finite"),
    ],
)
def test_bad_actions(fixed_env, action, message):
    fixed_env.reset()
    fixed_env.step([0.1, 0.1])
    time, qpos = fixed_env.physics.time(), fixed_env.physics.data.qpos.copy()
    with pytest.raises(ValueError, match=message):
        fixed_env.step(action)
    # refused before the physics moved
    assert fixed_env.physics.time() == time
    np.testing.assert_array_equal(fixed_env.physics.data.qpos, qpos)
    assert fixed_env.step([0.1, 0.1]).mid()  # and the episode goes on


def test_a_ring_goal_of_ones_choice():
    env = tasks.load("ring_goal", station="poly", seed=3, goal=(0.9, 0.1, -1.0))
    for _ in range(2):
        env.reset()
        np.testing.assert_array_equal(env.task.goal, [0.9, 0.1, -1.0])
    with pytest.raises(ValueError, match="outside Task 2's ring"):
        tasks.load("ring_goal", goal=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="inside the station"):
        tasks.load("ring_goal", goal=(0.0, 0.0, 0.0))
