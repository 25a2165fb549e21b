"""One episode, two players: the dm_env task (a batch of one) and the batched runner must play
the same seeds identically — poses, scans, commands, expert labels and episode ends."""

from __future__ import annotations

import numpy as np
import pytest

import marxbot_mj
from marxbot_mj.episode import rules as E
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.generate import GenerateConfig, make_runner
from marxbot_mj.world.geometry import goal_reached, pose_errors

RUNS = 3


class ScanPolicy:
    """A policy of the scan alone, so that the commands differ from the expert's."""

    def reset(self, n: int) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return _scan_command(obs.scan_distance)


def _scan_command(distance: np.ndarray) -> np.ndarray:
    near = distance.min(axis=-1)
    return np.stack([0.12 + 0.1 * np.tanh(near - 0.5), 0.12 - 0.05 * np.tanh(near)], axis=-1)


def _env_runs(config: E.EpisodeConfig, seed: int, policy: str) -> list[dict]:
    env = marxbot_mj.load(
        config.task,
        station=config.station,
        seed=seed,
        max_steps=config.max_steps,
        substeps=config.substeps,
        **config.perturbations.perturbed(),
    )
    out = []
    for _ in range(RUNS):
        timestep = env.reset()
        rec = {k: [] for k in ("robot_pose", "scan_distance", "scan_colour", "expert", "applied")}
        while not timestep.last():
            obs = timestep.observation
            expert = env.task.expert_action(env.physics)
            action = expert if policy == "expert" else _scan_command(obs["scan_distance"])
            rec["robot_pose"].append(obs["privileged_robot_pose"])
            rec["scan_distance"].append(obs["scan_distance"])
            rec["scan_colour"].append(obs["scan_colour"])
            rec["expert"].append(expert)
            timestep = env.step(action)
            rec["applied"].append(env.physics.data.ctrl.copy())
        rec = {k: np.array(v) for k, v in rec.items()}
        rec["final_pose"] = timestep.observation["privileged_robot_pose"]
        rec["at_goal"] = timestep.discount == 0.0
        at = goal_reached(*pose_errors(rec["robot_pose"], env.task.goal[None]))
        rec["steps_to_goal"] = int(np.argmax(at)) if at.any() else -1
        out.append(rec)
    return out


def _runner_runs(config: E.EpisodeConfig, seed: int, policy: str) -> dict[int, tuple]:
    initial, goals = draw_runs(
        config.task, "uniform", seed, RUNS, radius=config.start_radius,
        station_scale=config.station_scale,
    )  # fmt: skip
    runner = BatchRunner(config, capacity=RUNS, threads=1)
    chosen = ScanPolicy() if policy == "scan" else None
    return {
        run: (steps, result) for run, steps, result in runner.run(initial, goals, chosen, seed=seed)
    }


WORLDS = {
    "perfect": {},
    "5 substeps": {"substeps": 5},  # other physics: the dm_env task steps it alike
    "wheel noise": {"wheel_noise": 0.05},
    "every perturbation": {"ray_dropout": 0.05, "sector_dropout": 0.3, "grazing_dropout": 0.5,
                           "colour_noise": 0.2, "station_brightness": 0.9, "scan_noise": 0.01,
                           "scan_noise_proportional": 0.01, "range_bias": 0.01,
                           "range_scale": 0.01, "mount_yaw": 0.03, "wheel_noise": 0.05,
                           "wheel_bias": 0.05, "lag_steps": 2, "start_radius": 1.5},
    "station variants": {"station_scale": 1.1, "station_palette": "swapped", "distractors": 3},
    "variants and noise": {"station_scale": 0.9, "station_palette": "random", "distractors": 2,
                           "mount_yaw": 0.03, "colour_noise": 0.2, "lag_steps": 1},
}  # fmt: skip


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
@pytest.mark.parametrize("world", list(WORLDS))
@pytest.mark.parametrize("policy", ["expert", "scan"])
def test_the_task_and_the_runner_play_the_same_episodes(task, world, policy):
    config = E.EpisodeConfig(task=task, station="poly", **WORLDS[world])
    env_runs = _env_runs(config, seed=4, policy=policy)
    runner_runs = _runner_runs(config, seed=4, policy=policy)
    ended_at_goal = 0
    for run, env in enumerate(env_runs):
        steps, result = runner_runs[run]
        assert result["length"] == len(env["robot_pose"]), f"run {run} ends elsewhere"
        np.testing.assert_array_equal(steps["robot_pose"], env["robot_pose"])
        np.testing.assert_array_equal(steps["scan_distance"], env["scan_distance"])
        np.testing.assert_array_equal(steps["scan_colour"], env["scan_colour"])
        np.testing.assert_array_equal(
            steps["expert_command_clamped"], env["expert"].astype(np.float32)
        )
        # the motors' commands (float32 in datasets)
        np.testing.assert_array_equal(steps["applied_command"], env["applied"].astype(np.float32))
        np.testing.assert_array_equal(result["final_pose"], env["final_pose"])
        assert result["steps_to_goal"] == env["steps_to_goal"]
        ends_at_goal = result["length"] == result["steps_to_goal"] + 1 + config.steps_after_goal
        assert env["at_goal"] == (result["reached"] and ends_at_goal)
        ended_at_goal += env["at_goal"]
    if policy == "expert" and task == "fixed_goal" and world == "perfect":
        assert ended_at_goal == RUNS  # the comparison covers episodes that end at the goal


def test_stepping_the_runner_from_outside_plays_the_runs_of_run():
    config = GenerateConfig(runs=4, seed=9)
    initial, goals = draw_runs("fixed_goal", "uniform", 9, 4)
    played = {run: r for run, _, r in make_runner(config, threads=2).run(initial, goals, seed=9)}
    runner = BatchRunner(config.episode, capacity=4, threads=2)
    runner.reset(initial, goals, runs=np.arange(4), seeds=9)
    results: dict[int, dict] = {}
    while len(results) < 4:
        step = runner.step()
        assert np.all(step.reward >= 0) and np.all(step.reward <= 1)
        results.update(step.results)
    for run in range(4):
        assert results[run]["length"] == played[run]["length"]
        np.testing.assert_array_equal(results[run]["final_pose"], played[run]["final_pose"])


def test_a_stepped_runner_restarts_one_slot_while_the_others_go_on():
    config = E.EpisodeConfig(max_steps=5)
    initial, goals = draw_runs("fixed_goal", "uniform", 1, 3)
    runner = BatchRunner(config, capacity=2, threads=1)
    runner.reset(initial[:2], goals[:2], runs=[0, 1], seeds=1)
    for _ in range(3):
        runner.step(np.full((2, 2), 0.1))
    runner.reset(initial[2:], goals[2:], runs=[2], seeds=1, slots=[0])
    obs = runner.observation()
    np.testing.assert_allclose(obs.robot_pose[0], initial[2], atol=1e-9)
    step = runner.step(np.full((2, 2), 0.1))
    step = runner.step(np.full((2, 2), 0.1))
    assert step.done[1] and not step.at_goal[1] and step.results[1]["length"] == 5
    assert not step.done[0]
    assert runner.observation() is runner.observation()  # observed once a step


def test_commands_are_refused_unless_finite_and_clipped_otherwise():
    config = E.EpisodeConfig()
    rows = np.array([0, 1])
    command = np.array([[0.5, -0.5], [0.1, 0.2]])
    np.testing.assert_array_equal(
        E.apply_command(command, config, rows, [None, None]), [[0.3, -0.3], [0.1, 0.2]]
    )
    with pytest.raises(ValueError, match=r"must be finite wheel speeds .*slot 0 gave \[nan, 0.0\]"):
        E.apply_command(np.array([[np.nan, 0.0], [0.0, 0.0]]), config, rows, [None, None])
    with pytest.raises(ValueError, match=r"of shape \(2, 2\) .*got shape \(1, 2\)"):
        E.apply_command(np.array([[0.1, 0.0]]), config, rows, [None, None])
    # an empty slot's command is ignored, whatever it holds
    E.apply_command(np.array([[np.nan, 0.0], [0.0, 0.0]]), config, rows[1:], [None, None])


def test_scan_noise_touches_only_hits_and_stays_in_range():
    config = E.EpisodeConfig(scan_noise=0.05)
    distance = np.full((1, 180), 1.5, np.float32)
    distance[0, :10] = 0.02
    colour = np.zeros((1, 180, 3), np.uint8)
    noisy, _ = E.perturb_scans(distance, colour, config, np.array([0]), [E.run_noise(config, 0, 0)])
    assert np.all(noisy[0, 10:] == 1.5)
    assert np.all((noisy[0, :10] >= 0) & (noisy[0, :10] <= 1.5))
    assert not np.array_equal(noisy[0, :10], distance[0, :10])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task": "dock"}, "unknown task 'dock'"),
        ({"station": "plaid"}, "unknown station 'plaid'"),
        ({"max_steps": 0}, "max_steps must be an integer >= 1"),
        ({"steps_after_goal": -1}, "steps_after_goal must be an integer >= 0"),
        ({"wheel_noise": 2.0}, r"wheel_noise must be a number in \[0, 1\)"),
        ({"scan_noise": -0.1}, r"scan_noise must be a standard deviation"),
        ({"expert": "oracle"}, "unknown expert 'oracle'"),
    ],
)
def test_bad_episode_configs_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        E.EpisodeConfig(**kwargs)
