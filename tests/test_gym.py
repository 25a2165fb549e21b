"""The Gymnasium env (marxbot_mj.gym.DockingEnv): registration, Gymnasium's own checker without a
warning, spaces, info, terminated vs truncated, seeding, bad input, pickling and rendering."""

from __future__ import annotations

import math
import pickle
import re
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import marxbot_mj
import marxbot_mj.gym
from marxbot_mj.episode.runs import draw_run
from marxbot_mj.gym import INFO_KEYS, DockingEnv
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import pose_errors

FIXED, RING = "marxbot_mj/FixedGoal-v0", "marxbot_mj/RingGoal-v0"
POLICY_KEYS = {"scan_distance", "scan_colour", "goal"}


def _make(env_id: str = FIXED, **kwargs) -> DockingEnv:
    return gymnasium.make(env_id, **kwargs).unwrapped


# --- registration and Gymnasium's checker -----------------------------------------------------


def test_importing_the_package_registers_both_ids():
    for env_id, task in ((FIXED, "fixed_goal"), (RING, "ring_goal")):
        spec = gymnasium.spec(env_id)
        assert spec.kwargs == {"task": task}
        assert spec.max_episode_steps is None  # the episode's own rule ends it
        env = gymnasium.make(env_id, station="poly", max_steps=7, wheel_noise=0.02)
        assert isinstance(env.unwrapped, DockingEnv)
        assert env.unwrapped.config.task == task and env.unwrapped.config.station == "poly"
        assert env.unwrapped.config.max_steps == 7 and env.unwrapped.config.wheel_noise == 0.02
        env.close()


@pytest.mark.parametrize(("env_id", "station"), [(FIXED, "poly"), (RING, "mono")])
def test_gymnasiums_checker_passes_without_a_warning(env_id, station):
    env = gymnasium.make(env_id, station=station)
    no_gl = _gl_problem() is not None  # then the render check is left out (it renders)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=no_gl)  # renders: make(render_mode=...)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The checker's own advice to check the unwrapped env is the only warning it may give.
        warnings.filterwarnings("ignore", message=r".*is different from the unwrapped version")
        check_env(env, skip_render_check=no_gl)
    env.close()


def test_close_twice_is_allowed():
    env = _make()
    env.reset(seed=0)
    env.close()
    env.close()


# --- spaces and observations --------------------------------------------------------------------


def test_spaces_are_bounded_and_the_privileged_pose_is_left_out():
    env = _make(station="poly")
    space = env.observation_space
    assert set(space) == POLICY_KEYS
    assert space["scan_distance"].shape == (180,) and space["scan_distance"].dtype == np.float32
    np.testing.assert_array_equal(space["scan_distance"].low, 0.0)
    np.testing.assert_array_equal(space["scan_distance"].high, 1.5)
    assert space["scan_colour"].shape == (180, 3) and space["scan_colour"].dtype == np.uint8
    assert space["scan_colour"].low.min() == 0 and space["scan_colour"].high.max() == 255
    goal = space["goal"]
    assert goal.shape == (4,) and goal.dtype == np.float32
    np.testing.assert_array_equal(goal.low[2:], -1.0)
    np.testing.assert_array_equal(goal.high[2:], 1.0)
    assert goal.high[0] == pytest.approx(C.RING_GOAL_RADII[1]) and goal.high[0] >= 1.0844
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float64
    np.testing.assert_array_equal(env.action_space.high, 0.30)
    np.testing.assert_array_equal(env.action_space.low, -0.30)
    obs, info = env.reset(seed=0)
    assert set(obs) == POLICY_KEYS and obs in space
    assert "privileged_robot_pose" in info


def test_privileged_adds_the_true_pose_to_the_observation():
    env = _make(privileged=True, max_steps=3)
    assert set(env.observation_space) == POLICY_KEYS | {"privileged_robot_pose"}
    obs, info = env.reset(seed=2)
    np.testing.assert_array_equal(obs["privileged_robot_pose"], info["privileged_robot_pose"])
    assert not np.shares_memory(obs["privileged_robot_pose"], info["privileged_robot_pose"])


@pytest.mark.parametrize("env_id", [FIXED, RING])
def test_observations_stay_in_their_bounds_at_full_speed(env_id):
    """Straight ahead at the top speed for a whole episode: the pose reaches furthest."""
    env = _make(env_id, privileged=True, max_steps=60)
    obs, _ = env.reset(seed=5)
    start = obs["privileged_robot_pose"].copy()
    for _ in range(60):
        obs, _, terminated, truncated, _ = env.step(np.array([0.5, 0.5]))  # clipped to 0.30
        assert obs in env.observation_space
    assert truncated and not terminated
    assert 0.5 < math.hypot(*(obs["privileged_robot_pose"] - start)[:2]) <= 60 * 0.1 * 0.3


# --- info ---------------------------------------------------------------------------------------


def test_info_carries_success_errors_pose_and_the_experts_label():
    env = _make(station="poly")
    dm_env = marxbot_mj.load("fixed_goal", station="poly", seed=4)
    timestep = dm_env.reset()
    obs, info = env.reset(seed=4)
    assert tuple(info) == INFO_KEYS
    for key in ("is_success", "is_success_strict"):
        assert type(info[key]) is bool
    for key in ("position_error", "heading_error"):
        assert type(info[key]) is float
    for _ in range(3):  # the gym env is the dm_env task, label and all
        np.testing.assert_array_equal(
            info["expert_action"], dm_env.task.expert_action(dm_env.physics)
        )
        np.testing.assert_array_equal(
            info["privileged_robot_pose"], timestep.observation["privileged_robot_pose"]
        )
        np.testing.assert_array_equal(obs["scan_distance"], timestep.observation["scan_distance"])
        position, heading = pose_errors(info["privileged_robot_pose"], info["goal_pose"])
        assert info["position_error"] == position and info["heading_error"] == heading
        action = np.array([0.1, -0.05])
        obs, reward, *_, info = env.step(action)
        timestep = dm_env.step(action)
        assert reward == timestep.reward
    np.testing.assert_array_equal(info["goal_pose"], C.FIXED_GOAL)


def test_an_episode_at_the_goal_terminates_and_reports_success():
    env = _make(station="poly")
    obs, info = env.reset(seed=0)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        if terminated or truncated:
            break
    assert terminated and not truncated, "the expert docks within 200 steps"
    assert info["is_success_strict"] and info["is_success"]
    assert info["position_error"] < 1e-3 and info["heading_error"] < math.radians(0.5)
    assert reward > 0.98
    with pytest.raises(ResetNeeded, match="call reset"):
        env.step(np.zeros(2))


def test_the_time_limit_truncates():
    env = _make(max_steps=5)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for step in range(5):
        _, _, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, 2))
        assert not terminated and truncated == (step == 4)
    assert not info["is_success"]


def test_docking_success_is_looser_than_the_strict_tolerance():
    env = _make()
    env.reset(seed=0)
    # 1 cm and 3 deg off the goal: docked (2 cm, 5 deg), not at the goal (1 mm, 0.5 deg)
    goal = np.array(C.FIXED_GOAL)
    env.physics.set_robot_pose(goal[0] + 0.01, goal[1], goal[2] + math.radians(3))
    obs, _, _, _, info = env.step(np.zeros(2))
    assert info["is_success"] and not info["is_success_strict"]


# --- seeding ------------------------------------------------------------------------------------


def _trajectory(env: DockingEnv, seed: int | None, steps: int = 12) -> list:
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    actions = np.random.default_rng(7).uniform(-0.3, 0.3, (steps, 2))
    for action in actions:
        out.append(env.step(action))
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(np.array_equal(a, b))


@pytest.mark.parametrize("env_id", [FIXED, RING])
def test_a_seeded_reset_replays_the_episode_exactly(env_id):
    env = _make(env_id, station="poly", wheel_noise=0.05, scan_noise=0.01)
    first = _trajectory(env, seed=11)
    _trajectory(env, seed=None)  # another episode in between
    assert _same(first, _trajectory(env, seed=11))
    assert not _same(first[0], _trajectory(env, seed=12)[0])
    other = _make(env_id, station="poly", wheel_noise=0.05, scan_noise=0.01)  # a new env
    assert _same(first, _trajectory(other, seed=11))


def test_seed_s_plays_the_runs_of_seed_s_in_order():
    env = _make(RING)
    _, info = env.reset(seed=3)
    for run in range(3):
        initial, goal = draw_run("ring_goal", "uniform", 3, run)
        np.testing.assert_allclose(info["privileged_robot_pose"], initial, atol=1e-9)
        np.testing.assert_array_equal(info["goal_pose"], goal)
        _, info = env.reset()


def test_an_unseeded_env_draws_a_fresh_seed():
    a, b = _make(), _make()
    # Poses, not observations: two starts far from the station both see nothing.
    assert not _same(a.reset()[1]["privileged_robot_pose"], b.reset()[1]["privileged_robot_pose"])


# --- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"stations": "poly"},
            r"unknown option 'stations' \(did you mean 'station'\?\).*max_steps",
        ),
        (
            {"colour": "red"},
            r"unknown option 'colour' \(did you mean 'colour_range'\?\): it takes camera, colour",
        ),
        ({"station": "rainbow"}, r"station .*choose one of mono, poly"),
        ({"max_steps": 0}, r"max_steps must be an integer >= 1"),
        ({"render_mode": "depth_array"}, r"render_mode must be None or 'rgb_array'"),
        ({"camera": "side"}, r"unknown camera 'side': choose one of top, follow"),
        ({"width": 4000}, r"width must be an integer from 1 to 1280"),
        ({"privileged": "yes"}, r"privileged must be True or False"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")  # Gymnasium's, first
def test_bad_options_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gymnasium.make(FIXED, **kwargs)


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), [0.1, np.nan], 0.2])
def test_bad_actions_are_refused(action):
    env = _make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be 2 finite wheel speeds.*\[left, right\]"):
        env.step(action)


def test_bad_resets_are_refused():
    env = _make()
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2))
    for seed in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed must be a non-negative integer"):
            env.reset(seed=seed)
    with pytest.raises(ValueError, match="reset\\(\\) takes no options"):
        env.reset(options={"start": 0})


def test_the_env_pickles_as_its_arguments():
    env = _make(RING, station="poly", privileged=True, max_steps=9)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.config == env.config and copy.observation_space == env.observation_space
    assert _same(_trajectory(copy, seed=1, steps=3), _trajectory(env, seed=1, steps=3))


# --- cameras and rendering ----------------------------------------------------------------------


def test_the_scene_has_the_two_cameras(poly_physics):
    model = poly_physics.model
    top = model.name2id(C.TOP_CAMERA, "camera")
    follow = model.name2id(C.FOLLOW_CAMERA, "camera")
    assert model.cam_bodyid[top] == 0  # the world's
    assert model.cam_bodyid[follow] == model.name2id(C.ROBOT_BODY, "body")
    assert model.cam_mode[follow] == 2  # mjCAMLIGHT_TRACKCOM


def _gl_problem() -> str | None:
    """Why no offscreen OpenGL context can be made here, or None where one can."""
    from dm_control import _render

    if _render.BACKEND is None:
        return "no OpenGL backend for offscreen rendering (MUJOCO_GL=disable or none found)"
    try:
        _render.Renderer(max_width=8, max_height=8).free()
    except Exception as error:  # noqa: BLE001 - any failure to make a context means no GL here
        return f"no OpenGL context can be made here ({type(error).__name__}: {error})"
    return None


def _need_gl() -> None:
    if (problem := _gl_problem()) is not None:
        pytest.skip(problem)


def _pixel(physics, camera: str, point, width: int, height: int) -> tuple[int, int]:
    """(row, column) where `camera` sees the world point (pinhole model of MuJoCo's camera)."""
    cam = physics.model.name2id(camera, "camera")
    local = physics.data.cam_xmat[cam].reshape(3, 3).T @ (
        np.asarray(point) - physics.data.cam_xpos[cam]
    )
    focal = height / 2 / math.tan(math.radians(physics.model.cam_fovy[cam]) / 2)
    return (
        round(height / 2 - focal * local[1] / -local[2]),
        round(width / 2 + focal * local[0] / -local[2]),
    )


def _colour_at(frame: np.ndarray, pixel: tuple[int, int], r: int = 2) -> np.ndarray:
    row, col = pixel
    return frame[row - r : row + r + 1, col - r : col + r + 1].reshape(-1, 3).mean(0)


def _robot_top(physics) -> np.ndarray:
    x, y, _ = physics.robot_pose()
    return np.array([x, y, 0.125])  # the chassis lid


@pytest.mark.parametrize("station", ["poly", "mono"])
def test_the_top_camera_shows_the_station_and_the_robot(station):
    _need_gl()
    env = _make(station=station, render_mode="rgb_array", width=480, height=400)
    env.reset(seed=3)
    frame = env.render()
    assert frame.shape == (400, 480, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 50, "a blank or flat frame"
    physics = env.physics
    for name in C.STATION_GEOMS:
        top = physics.named.data.geom_xpos[name] + [0, 0, physics.named.model.geom_size[name][2]]
        rgb = _colour_at(frame, _pixel(physics, "top", top, 480, 400))
        if station == "mono":  # (0, 0.5, 0.5): teal
            assert rgb[1] > rgb[0] + 40 and abs(rgb[1] - rgb[2]) < 20, (name, rgb)
        elif name == "station_back":  # yellow
            assert min(rgb[:2]) > rgb[2] + 80, (name, rgb)
        else:  # red, green
            channel = 0 if name == "station_arm_left" else 1
            assert rgb[channel] > np.delete(rgb, channel).max() + 60, (name, rgb)
    robot = _colour_at(frame, _pixel(physics, "top", _robot_top(physics), 480, 400))
    floor = frame[:20, :20].reshape(-1, 3).max(0)
    assert robot.min() > floor.max() + 20, "the robot's light grey lid shows on the floor"


def test_the_follow_camera_keeps_the_robot_in_view():
    _need_gl()
    env = _make(station="poly")
    env.reset(seed=3)
    for _ in range(2):
        frame = env.physics.render(240, 320, camera_id=C.FOLLOW_CAMERA)
        row, col = _pixel(env.physics, C.FOLLOW_CAMERA, _robot_top(env.physics), 320, 240)
        assert abs(row - 120) < 40 and abs(col - 160) < 20, "the robot is near the centre"
        lid, corner = _colour_at(frame, (row, col)), frame[:10, :10].reshape(-1, 3).mean(0)
        assert lid.min() > corner.max() + 20
        for _ in range(20):
            env.step(np.array([0.3, 0.3]))


def test_the_docs_loop_example_prints_what_the_docs_say(capsys):
    """docs/GYM.md's plain loop, run as written (it renders)."""
    _need_gl()
    text = (Path(__file__).parent.parent / "docs" / "GYM.md").read_text()
    example = text.split("A plain loop", 1)[1]
    code = example.split("```python\n", 1)[1].split("```", 1)[0]
    expected = re.search(r"It prints `([^`]+)`", example).group(1)
    exec(compile(code, "docs/GYM.md", "exec"), {})
    assert capsys.readouterr().out.strip() == expected
