"""What the dm_env task's speed-ups must not change (issue 33, item 4): its model is the batched
runner's (no rangefinder sensors evaluated every substep), its scan is what the runner's
scanner casts from the same physics state, to the bit, and its expert, run only when a label is
asked for, labels every state as it would running every step. Speed itself is measured by
`marxbot-mj bench physics`, not here."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import marxbot_mj
from marxbot_mj.episode import rules as E
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.world import constants as C
from marxbot_mj.world.scene import build_model, model_hash

_ROW = np.array([0])


def _wander(t: int) -> np.ndarray:
    """Commands that sweep the robot round, so that its scans see the station and miss it."""
    return np.array([0.12 + 0.1 * np.sin(0.07 * t), 0.12 - 0.1 * np.cos(0.05 * t)])


@pytest.mark.parametrize("station", ["mono", "poly"])
def test_the_task_compiles_the_runners_model_without_rangefinders(station):
    env = marxbot_mj.load("fixed_goal", station=station, seed=0)
    model = env.physics.model.ptr
    assert not np.any(model.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER)
    assert model_hash(model) == model_hash(build_model(station, rangefinders=False))
    # the contact sensor stays: Physics.touches_station reads it
    assert model.nsensor == 1 and model.sensor_type[0] == mujoco.mjtSensor.mjSENS_CONTACT
    timestep = env.reset()
    for name, spec in env.observation_spec().items():
        value = timestep.observation[name]
        assert value.shape == spec.shape and value.dtype == spec.dtype, name


@pytest.mark.parametrize(
    ("task", "station", "colour_range"),
    [("fixed_goal", "poly", C.SCAN_RANGE), ("ring_goal", "mono", np.inf)],
)
def test_the_tasks_scan_is_what_the_runners_scanner_casts_from_the_same_state(
    task, station, colour_range
):
    """Bit for bit (no tolerance): both cast with the one `scanner.Scanner` in the robot-free
    scene, from the pose and height read from the same qpos."""
    env = marxbot_mj.load(task, station=station, seed=7, colour_range=colour_range)
    runner = BatchRunner(E.EpisodeConfig(task=task, station=station), capacity=1, threads=1)
    lane = runner.lanes[0]
    hits = steps = 0
    for _ in range(2):
        timestep = env.reset()
        t = 0
        while True:
            lane.qpos[0] = env.physics.data.qpos  # the runner's simulation in the task's state
            distance, colour = lane.scan(_ROW, lane.poses(1), colour_range)
            obs = timestep.observation
            np.testing.assert_array_equal(obs["scan_distance"], distance[0])
            np.testing.assert_array_equal(obs["scan_colour"], colour[0])
            assert obs["scan_distance"].dtype == np.float32 and obs["scan_colour"].dtype == np.uint8
            hits += int(np.sum(distance[0] < C.SCAN_RANGE))
            steps += 1
            if timestep.last() or t == 60:
                break
            timestep = env.step(_wander(t))
            t += 1
    assert steps > 100 and hits > 1000  # the poses really do see the station


def _assert_same_memory(expert, reference) -> None:
    """Every array of the expert's state equals the reference's (gear, mode, leg, its age ...),
    so that its next labels cannot differ either."""
    state = {k: v for k, v in vars(expert).items() if isinstance(v, np.ndarray)}
    assert state and state.keys() == {
        k for k, v in vars(reference).items() if isinstance(v, np.ndarray)
    }
    for name, value in state.items():
        np.testing.assert_array_equal(value, getattr(reference, name), err_msg=name)


@pytest.mark.parametrize("expert", ["smooth", "paper"])
def test_labels_asked_now_and_then_are_those_asked_every_step(expert):
    """The expert is stateful: run only when asked, it must still have seen every state."""
    every, sometimes = (
        marxbot_mj.load("fixed_goal", station="poly", seed=3, expert=expert) for _ in range(2)
    )
    compared = 0
    for episode in range(3):
        a, b = every.reset(), sometimes.reset()
        t = 0
        while not a.last():
            label = every.task.expert_action(every.physics)
            if (t % 7 == 0, t % 5 == 3, False)[episode]:  # the last episode: never until its end
                asked = sometimes.task.expert_action(sometimes.physics)
                np.testing.assert_array_equal(asked, label)
                _assert_same_memory(sometimes.task._expert, every.task._expert)
                compared += 1
            np.testing.assert_array_equal(
                a.observation["privileged_robot_pose"], b.observation["privileged_robot_pose"]
            )
            action = label if episode != 1 else _wander(t)  # the expert drives, or not
            a, b = every.step(action), sometimes.step(action)
            t += 1
        assert b.last()
        # asked for at the end, it has caught up
        np.testing.assert_array_equal(
            sometimes.task.expert_action(sometimes.physics),
            every.task.expert_action(every.physics),
        )
        _assert_same_memory(sometimes.task._expert, every.task._expert)
    assert compared > 10
