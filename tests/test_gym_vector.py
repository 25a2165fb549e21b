"""The vector env (marxbot_mj.gym.DockingVectorEnv) against Gymnasium's vector API: spaces, info
layout, NEXT_STEP autoreset, per-env seeds, and step for step the same as SyncVectorEnv over N
single envs (the runner and the dm_env task play identical episodes); the runner's hold/release
hook; bad input; the benchmark."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from marxbot_mj.episode import rules as E
from marxbot_mj.episode.runs import draw_run, draw_runs
from marxbot_mj.gym import INFO_KEYS, DockingVectorEnv
from marxbot_mj.runner.batch import BatchRunner

FIXED, RING = "marxbot_mj/FixedGoal-v0", "marxbot_mj/RingGoal-v0"


def _same(a, b, where: str = "") -> None:
    """Equal to the bit, with the same types, dtypes and shapes (dicts: the same keys)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"{where}: keys {sorted(a)} vs {sorted(b)}"
        for key in a:
            _same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    else:
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert (a.dtype, a.shape) == (b.dtype, b.shape), (
            f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        )
        np.testing.assert_array_equal(a, b, err_msg=where)


# --- the API ------------------------------------------------------------------------------------


def test_make_vec_gives_the_runner_env_with_batched_spaces():
    envs = gymnasium.make_vec(FIXED, num_envs=3, station="poly", max_steps=11)
    single = gymnasium.make(FIXED, station="poly")
    assert isinstance(envs, DockingVectorEnv) and envs.num_envs == 3
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.config == E.EpisodeConfig(station="poly", max_steps=11)
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.observation_space == batch_space(single.observation_space, 3)
    assert envs.action_space == batch_space(single.action_space, 3)
    assert envs.action_space.shape == (3, 2) and envs.action_space.dtype == np.float64
    obs, info = envs.reset(seed=0)
    assert obs in envs.observation_space
    assert obs["scan_distance"].shape == (3, 180) and obs["scan_distance"].dtype == np.float32
    assert obs["scan_colour"].shape == (3, 180, 3) and obs["scan_colour"].dtype == np.uint8
    assert obs["goal"].shape == (3, 4) and obs["goal"].dtype == np.float32
    assert set(info) == set(INFO_KEYS) | {f"_{key}" for key in INFO_KEYS}
    assert info["is_success"].dtype == bool and info["position_error"].dtype == np.float64
    assert info["expert_action"].shape == (3, 2) and info["privileged_robot_pose"].shape == (3, 3)
    assert all(info[f"_{key}"].all() for key in INFO_KEYS)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert obs in envs.observation_space
    assert reward.shape == (3,) and reward.dtype == np.float64
    assert terminated.dtype == bool and truncated.dtype == bool
    envs.close()
    assert envs.closed
    with pytest.raises(RuntimeError, match="the env is closed"):
        envs.step(np.zeros((3, 2)))


def test_privileged_adds_the_pose_to_the_batch():
    envs = DockingVectorEnv(2, "ring_goal", privileged=True)
    obs, info = envs.reset(seed=1)
    assert obs in envs.observation_space
    np.testing.assert_array_equal(obs["privileged_robot_pose"], info["privileged_robot_pose"])


def test_each_call_returns_new_arrays():
    envs = DockingVectorEnv(2)
    first = envs.reset(seed=0)
    second = envs.step(np.zeros((2, 2)))
    for key in first[0]:
        assert not np.shares_memory(first[0][key], second[0][key]), key
    for key in INFO_KEYS:
        assert not np.shares_memory(first[1][key], second[4][key]), key


# --- the same as SyncVectorEnv over single envs, step for step ---------------------------------


def _play_both(env_id: str, n: int, steps: int, seed: int, noise: float, **options) -> np.ndarray:
    """Step our vector env and Gymnasium's SyncVectorEnv of n single envs (each a DockingEnv
    through the dm_env task) with the same actions, checking every return for equality; the
    actions: the expert's label, perturbed by `noise`. Returns the (steps, n) ends seen."""
    ours = gymnasium.make_vec(env_id, num_envs=n, **options)
    sync = gymnasium.make_vec(env_id, num_envs=n, vectorization_mode="sync", **options)
    assert sync.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert ours.single_observation_space == sync.single_observation_space
    mine = ours.reset(seed=seed)
    _same(mine, sync.reset(seed=seed), "reset")
    rng = np.random.default_rng(seed)
    ends = np.zeros((steps, n), int)
    for t in range(steps):
        actions = mine[-1]["expert_action"] + rng.normal(0.0, noise, (n, 2))
        mine = ours.step(actions)
        _same(mine, sync.step(actions), f"step {t}")
        ends[t] = mine[2] * 2 + mine[3]  # 2: terminated, 1: truncated
    return ends


def test_env_i_plays_what_a_single_env_of_its_seed_plays_through_truncations_and_noise():
    ends = _play_both(
        FIXED, 3, 95, seed=7, noise=0.05, station="poly", wheel_noise=0.05, scan_noise=0.01,
        max_steps=30,
    )  # fmt: skip
    assert (ends == 1).sum() == 9  # three truncated episodes each, then autoreset


def test_env_i_plays_what_a_single_env_of_its_seed_plays_through_terminations():
    ends = _play_both(FIXED, 2, 240, seed=1, noise=0.0, station="mono")
    assert (ends == 2).sum() >= 2  # the expert docks: terminal states, not time limits


def test_ring_goal_envs_agree_too():
    _play_both(RING, 2, 40, seed=3, noise=0.1, station="poly", max_steps=15)


# --- autoreset and seeds --------------------------------------------------------------------------


def test_next_step_autoreset_returns_the_final_state_then_the_next_episode():
    envs = DockingVectorEnv(3, "fixed_goal", max_steps=3)
    obs, info = envs.reset(seed=20)
    poses = [info["privileged_robot_pose"]]
    for _ in range(3):
        obs, reward, terminated, truncated, info = envs.step(np.full((3, 2), 0.2))
        poses.append(info["privileged_robot_pose"])
    assert truncated.all() and not terminated.any()
    assert np.all(np.hypot(*(poses[3] - poses[2])[:, :2].T) > 0.01)  # the final state, moved on
    # The next step ignores the actions (even NaN) and starts each env's next episode.
    obs, reward, terminated, truncated, info = envs.step(np.full((3, 2), np.nan))
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(reward, 0.0)
    for i in range(3):
        single = gymnasium.make(FIXED, max_steps=3).unwrapped
        single.reset(seed=20 + i)
        first, single_info = single.reset()  # its episode 1
        for key in obs:
            np.testing.assert_array_equal(obs[key][i], first[key])
        initial, _ = draw_run("fixed_goal", "uniform", 20 + i, 1)
        np.testing.assert_allclose(info["privileged_robot_pose"][i], initial, atol=1e-9)
    # ... and then runs on.
    obs, reward, terminated, truncated, info = envs.step(np.full((3, 2), 0.2))
    assert np.all(reward > 0) and not truncated.any()


def test_a_list_of_seeds_seeds_each_env_alone():
    envs = DockingVectorEnv(2, "fixed_goal", max_steps=4)
    envs.reset(seed=[5, 9])
    assert envs.seeds == [5, 9]
    envs.step(np.zeros((2, 2)))
    _, info = envs.reset(seed=[None, 9])  # env 0: its next episode; env 1: seed 9 afresh
    for i, (seed, run) in enumerate([(5, 1), (9, 0)]):
        initial, _ = draw_run("fixed_goal", "uniform", seed, run)
        np.testing.assert_allclose(info["privileged_robot_pose"][i], initial, atol=1e-9)
    _, info = envs.reset(seed=[5, None])
    for i, (seed, run) in enumerate([(5, 0), (9, 1)]):
        initial, _ = draw_run("fixed_goal", "uniform", seed, run)
        np.testing.assert_allclose(info["privileged_robot_pose"][i], initial, atol=1e-9)


def _trajectory(envs: DockingVectorEnv, seed, steps: int = 8) -> list:
    out = [envs.reset(seed=seed)]
    actions = np.random.default_rng(3).uniform(-0.3, 0.3, (steps, envs.num_envs, 2))
    out += [envs.step(a) for a in actions]
    return out


def test_a_seeded_reset_replays_the_batch_exactly():
    envs = DockingVectorEnv(3, "ring_goal", station="poly", wheel_noise=0.03, max_steps=5)
    first = _trajectory(envs, seed=4)
    _trajectory(envs, seed=None)
    _same(first, _trajectory(envs, seed=4))
    _same(first, _trajectory(DockingVectorEnv(3, "ring_goal", station="poly", wheel_noise=0.03,
                                              max_steps=5), seed=4))  # fmt: skip
    _same(first, _trajectory(envs, seed=[4, 5, 6]))
    other = _trajectory(envs, seed=5)[0][1]["privileged_robot_pose"]
    assert not np.array_equal(first[0][1]["privileged_robot_pose"], other)
    np.testing.assert_array_equal(first[0][1]["privileged_robot_pose"][1], other[0])  # seed 5


def test_unseeded_envs_draw_fresh_seeds():
    a, b = DockingVectorEnv(2), DockingVectorEnv(2)
    a.reset(), b.reset()
    assert len({*a.seeds, *b.seeds}) == 4


# --- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"stations": "poly"}, r"unknown option 'stations' \(did you mean 'station'\?\)"),
        ({"max_episode_steps": 50}, r"takes no max_episode_steps: pass max_steps=\.\.\."),
        ({"render_mode": "rgb_array"}, r"does not render: render a single env"),
        ({"wheel_noise": 2.0}, r"wheel_noise must be a number in \[0, 1\)"),
    ],
)
def test_bad_options_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gymnasium.make_vec(FIXED, num_envs=2, **kwargs)


@pytest.mark.parametrize("num_envs", [0, -1, 2.5, True])
def test_bad_env_counts_are_refused(num_envs):
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        DockingVectorEnv(num_envs)


def test_bad_actions_and_seeds_are_refused():
    envs = DockingVectorEnv(2)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        envs.step(np.zeros((2, 2)))
    envs.reset(seed=0)
    for bad in (np.zeros(2), np.zeros((3, 2)), np.zeros((2, 3))):
        with pytest.raises(
            ValueError, match=r"actions must have shape \(2, 2\), one \(left, right\)"
        ):
            envs.step(bad)
    with pytest.raises(ValueError, match=r"actions of envs \[1\] are not finite"):
        envs.step(np.array([[0.1, 0.1], [np.inf, 0.0]]))
    with pytest.raises(ValueError, match=r"one per env \(2\), got 3"):
        envs.reset(seed=[1, 2, 3])
    for seed in (-1, "7", 1.5):
        with pytest.raises(ValueError, match="seed must be"):
            envs.reset(seed=seed)
    with pytest.raises(ValueError, match=r"reset\(\) takes no options"):
        envs.reset(options={"reset_mask": np.ones(2, bool)})


# --- the runner's hook ----------------------------------------------------------------------------


def test_a_held_run_is_observed_once_more_and_blocks_the_next_step():
    config = E.EpisodeConfig(max_steps=2)
    initial, goals = draw_runs("fixed_goal", "uniform", 0, 2)
    runner = BatchRunner(config, capacity=2, threads=1)
    runner.reset(initial, goals, runs=[0, 1], seeds=0)
    runner.step(np.full((2, 2), 0.2), hold=True)
    step = runner.step(np.full((2, 2), 0.2), hold=True)
    assert step.done.all()
    final = runner.observation()
    assert final.active.all()  # still observed: the final state's scan and label
    np.testing.assert_array_equal(final.robot_pose[0], step.results[0]["final_pose"])
    with pytest.raises(RuntimeError, match=r"slots \[0, 1\] hold runs that ended"):
        runner.step(np.zeros((2, 2)))
    runner.release([0])
    with pytest.raises(ValueError, match="release\\(\\) takes slots held"):
        runner.release([0])
    runner.reset(initial[:1], goals[:1], runs=[2], seeds=0, slots=[1])
    step = runner.step(np.zeros((2, 2)))  # slot 0 empty, slot 1 a new run
    assert not step.done.any() and runner.observation().active.tolist() == [False, True]


# --- the benchmark ------------------------------------------------------------------------------


def test_the_vector_benchmark_reports_both_rates_and_their_ratio(capsys):
    from marxbot_mj.bench import bench_vector

    result = bench_vector(envs=4, episodes=1, threads=2, repeat=2)
    assert result["envs"] == 4 and result["threads"] == 2 and len(result["ratios"]) == 2
    assert result["ratio_to_runner"] in result["ratios"]
    assert 0.05 < result["ratio_to_runner"] < 20  # both sides really ran
    assert result["vector_control_steps_per_s"] > 0 and result["runner_run_control_steps_per_s"] > 0
    assert result["vector_env_steps_per_s"] >= result["vector_control_steps_per_s"]
    assert "ratio" in capsys.readouterr().out
    with pytest.raises(ValueError, match="envs must be a positive integer"):
        bench_vector(envs=0)
