"""N docking robots as one Gymnasium VectorEnv, stepped together by the batched runner.

`BatchRunner` steps every robot's physics and scan on all cores, through the same episode rules
as the dm_env task, so env i here plays exactly what a `DockingEnv` reset with env i's seed plays
(step for step, to the bit; tests/test_gym_vector.py), and what `SyncVectorEnv` over N of them
returns, at the runner's speed.

Autoreset: `AutoresetMode.NEXT_STEP`, Gymnasium's default. The step that ends env i's episode
returns that episode's final observation and info; the next step ignores env i's action, starts
its next episode and returns its first observation, with reward 0 and neither flag set. It suits
the runner: every state is observed exactly once, as in the dm_env task (an observation draws
scan noise and moves the expert's state), and the final state is observed through
`BatchRunner.step(hold=True)`, which keeps an ended run in its slot for one more observation.

Seeds: `reset(seed=S)` gives env i the seed S + i (a list gives each its own), and env i's k-th
episode since is run k of its seed: `runs.draw_run(task, "uniform", seed_i, k)` and that run's
noise streams. `reset()` without a seed starts each env's next episode of its own stream.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from marxbot_mj.episode import rules as E
from marxbot_mj.episode.runs import draw_run
from marxbot_mj.gym import common
from marxbot_mj.runner.backend import Simulator
from marxbot_mj.runner.batch import BatchRunner

_REFUSED = {
    "render_mode": "the vector env does not render: render a single env "
    "(gymnasium.make(id, render_mode='rgb_array'))",
    "max_episode_steps": "pass max_steps=..., the episode's own limit in control steps "
    "(a time limit that truncates)",
}


class DockingVectorEnv(VectorEnv):
    """`num_envs` robots on the docking task `task`, on `threads` simulation threads (0: all
    cores) of the `backend` ('mujoco'; 'warp': MuJoCo Warp on `backend_device`, docs/WARP.md);
    `options` are the other fields of `EpisodeConfig`, as for `DockingEnv`."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        task: str = "fixed_goal",
        *,
        privileged: bool = False,
        threads: int = 0,
        backend: str = "mujoco",
        backend_device: str | None = None,
        **options: Any,
    ):
        where = f"DockingVectorEnv({task!r})"
        for name, fix in _REFUSED.items():
            if name in options:
                raise ValueError(f"{where} takes no {name}: {fix}")
        common.check_options(options, (*common.EPISODE_OPTIONS, "privileged", "threads"), where)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = E.EpisodeConfig(task=task, **options)
        self.num_envs, self.privileged = int(num_envs), common.check_privileged(privileged)
        observations, action = common.task_spaces(self.config)
        self.single_observation_space = common.policy_space(observations, privileged)
        self.single_action_space = action
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(self.metadata)  # per instance, as make_vec's spec is
        simulator = Simulator(backend, backend_device)
        self._runner = BatchRunner(self.config, self.num_envs, threads, simulator)
        self._seeds: list[int | None] = [None] * self.num_envs
        self._episodes = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, bool)  # envs whose episode ended last step
        self._started = False

    @property
    def seeds(self) -> list[int | None]:
        """Each env's seed: env i's episodes are runs 0, 1, ... of seeds[i]."""
        return list(self._seeds)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if self.closed:
            raise RuntimeError("the env is closed")
        if options:
            raise ValueError(f"reset() takes no options, got {sorted(options)}")
        seeds = self._seed_list(seed)
        super().reset(seed=int(seed) if isinstance(seed, int | np.integer) else None)
        for i, s in enumerate(seeds):
            if s is not None:
                self._seeds[i], self._episodes[i] = int(s), 0
            elif self._seeds[i] is None:  # never seeded: a fresh seed, as a single env takes
                self._seeds[i], self._episodes[i] = int(np.random.SeedSequence().entropy), 0
            else:
                self._episodes[i] += 1
        self._start(np.arange(self.num_envs))
        self._autoreset[:] = False
        self._started = True
        obs, info = self._observe()
        return obs, info

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.closed or not self._started:
            raise RuntimeError("the env is closed" if self.closed else "call reset() before step()")
        actions = self._check_actions(actions)
        restart = np.flatnonzero(self._autoreset)
        if len(restart):
            self._runner.release(restart)  # their final state was observed last step
        result = self._runner.step(actions, hold=True)
        terminated = result.at_goal.copy()
        truncated = result.done & ~result.at_goal
        if len(restart):
            self._episodes[restart] += 1
            self._start(restart)
        obs, info = self._observe()
        reward = common.reward(info)
        reward[restart] = 0.0
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self._runner = None  # the batches' threads go with it

    # --- helpers ------------------------------------------------------------------------------

    def _seed_list(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            common.check_seed(seed)
            return [int(seed) + i for i in range(self.num_envs)]
        if isinstance(seed, str) or not isinstance(seed, Sequence):
            raise ValueError(f"seed must be None, an integer or a list of them, got {seed!r}")
        if len(seed) != self.num_envs:
            raise ValueError(
                f"a list of seeds needs one per env ({self.num_envs}), got {len(seed)}"
            )
        for s in seed:
            common.check_seed(s)
        return list(seed)

    def _check_actions(self, actions: Any) -> np.ndarray:
        shape = np.shape(actions)
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2), one (left, right) wheel speed "
                f"pair in m/s for each env, got shape {shape}"
            )
        bad = np.flatnonzero(~np.all(np.isfinite(actions), axis=1) & ~self._autoreset)
        if len(bad):
            raise ValueError(f"actions of envs {bad.tolist()} are not finite: {actions[bad]!r}")
        return actions

    def _start(self, envs: np.ndarray) -> None:
        """Begin each env's current episode of its own seed stream in its slot."""
        runs = self._episodes[envs]
        seeds = [self._seeds[i] for i in envs]
        task, radius = self.config.task, self.config.start_radius
        pairs = [
            draw_run(
                task, "uniform", s, int(k), radius=radius, station_scale=self.config.station_scale
            )
            for s, k in zip(seeds, runs, strict=True)
        ]
        initial = np.array([p[0] for p in pairs]).reshape(len(envs), 3)
        goals = np.array([p[1] for p in pairs]).reshape(len(envs), 3)
        self._runner.reset(initial, goals, runs, np.array(seeds, dtype=object), slots=envs)

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        o = self._runner.observation()  # observed once a step (it draws noise, moves the expert)
        obs = {
            "goal": o.goal.copy(),
            "scan_colour": o.scan_colour.copy(),
            "scan_distance": o.scan_distance.copy(),
        }
        if self.privileged:
            obs[common.PRIVILEGED] = o.robot_pose.copy()
        info = common.infos(o.robot_pose, o.goal_pose, o.expert_command)
        # Gymnasium's vector info layout: each key beside a mask `_key` of the envs that have it.
        for key in common.INFO_KEYS:
            info[f"_{key}"] = np.ones(self.num_envs, bool)
        return obs, info
