"""One docking task as a Gymnasium env: Shimmy's DmControlCompatibilityV0 over our dm_env task.

Shimmy converts the specs, the timesteps (dm_env's discount 0 at the goal: terminated; the time
limit, discount 1: truncated) and renders through dm_control. This subclass adds what Shimmy
cannot know about the task:

* `reset(seed=S)` plays episode 0 of seed S (Shimmy reseeds dm_control's `task.random`, which
  our task does not use: every episode draws from its own run's streams, `runs.draw_run`), and
  `reset()` the next episode of the same stream, so seed S's episodes are runs 0, 1, ... of a
  dataset of seed S;
* the privileged pose leaves the observation unless `privileged=True`; `info` carries it, the
  pose errors, success flags and the expert's label (`common.INFO_KEYS`);
* `step()` after the end refuses, where dm_env would silently start a new episode;
* metadata: rgb_array rendering only (Shimmy's "human" needs a display, and its render_fps is
  1000x the control timestep), 10 frames per second, one per control step;
* `close()` may be called twice (Shimmy's frees the physics again).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import EzPickle
from shimmy.dm_control_compatibility import DmControlCompatibilityV0

from marxbot_mj.episode import environment as tasks
from marxbot_mj.gym import common
from marxbot_mj.world import constants as C

RENDER_MODES = ("rgb_array",)
_RENDER = ("render_mode", "privileged", "camera", "width", "height")


class DockingEnv(DmControlCompatibilityV0):
    """The docking task `task` ("fixed_goal" or "ring_goal"); `options` are the other fields of
    `EpisodeConfig` (station, max_steps, steps_after_goal, wheel_noise, scan_noise, expert).

    Observations: a Dict of scan_distance (180,) float32 in [0, 1.5] m, scan_colour (180, 3)
    uint8, goal (4,) float32 (x, y, cos yaw, sin yaw), and with `privileged` the true pose.
    Actions: (2,) float64 left and right rim speeds in m/s, within +-0.30 (larger: clipped).
    Rendering (`render_mode="rgb_array"`): `camera` "top" or "follow", width x height pixels.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": common.RENDER_FPS}

    def __init__(
        self,
        task: str = "fixed_goal",
        *,
        render_mode: str | None = None,
        privileged: bool = False,
        camera: str = C.TOP_CAMERA,
        width: int = 480,
        height: int = 480,
        **options: Any,
    ):
        where = f"DockingEnv({task!r})"
        common.check_options(options, (*common.EPISODE_OPTIONS, *_RENDER), where)
        if render_mode not in (None, *RENDER_MODES):
            raise ValueError(
                f"render_mode must be None or 'rgb_array' (frames as arrays), got {render_mode!r}"
            )
        common.check_privileged(privileged)
        env = tasks.load(task, **options)  # EpisodeConfig refuses bad values, by name
        _check_camera(env.physics.model.ptr, camera, width, height)
        super().__init__(
            env,
            render_mode=render_mode,
            render_kwargs={"camera_id": camera, "width": width, "height": height},
        )
        # Shimmy pickles the dm_env (which does not pickle): pickle our arguments instead.
        EzPickle.__init__(
            self,
            task,
            render_mode=render_mode,
            privileged=privileged,
            camera=camera,
            width=width,
            height=height,
            **options,
        )
        # Our own, per instance: Shimmy writes render_fps = 1000 x dt into the class's dict.
        self.metadata = {"render_modes": list(RENDER_MODES), "render_fps": common.RENDER_FPS}
        self.config, self.privileged = env.task.config, bool(privileged)
        self.observation_space = common.policy_space(self.observation_space, privileged)
        self._ended, self._closed = True, False

    @property
    def task(self) -> tasks.DockingTask:
        return self._env.task

    @property
    def physics(self):
        """The dm_control Physics (for `physics.render(camera_id="follow")` and the like)."""
        return self._env.physics

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if options:
            raise ValueError(f"reset() takes no options, got {sorted(options)}")
        common.check_seed(seed)
        if seed is not None:
            # The next episode is episode 0 of `seed` (DockingTask.initialize_episode adds 1).
            self.task.seed, self.task.episode = int(seed), -1
        obs, _ = super().reset(seed=None if seed is None else int(seed), options=options)
        self._ended = False
        return self._observation(obs), self._info(obs)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._ended:
            raise ResetNeeded("the episode has ended (or not begun): call reset() before step()")
        action = _check_action(action)
        obs, reward, terminated, truncated, _ = super().step(action)
        self._ended = terminated or truncated
        return self._observation(obs), float(reward), terminated, truncated, self._info(obs)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            super().close()

    def _observation(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {key: obs[key] for key in self.observation_space}

    def _info(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        expert = self.task.expert_action(self.physics)
        info = common.infos(obs[common.PRIVILEGED][None], self.task.goal[None], expert[None])
        return common.single(info)


def _check_action(action: Any) -> np.ndarray:
    shape = np.shape(action)
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (2,) or not np.all(np.isfinite(action)):
        raise ValueError(
            "action must be 2 finite wheel speeds, np.array([left, right]) in m/s within "
            f"+-{C.MAX_WHEEL_SPEED} (larger ones are clipped), got shape {shape}: {action!r}"
        )
    return action


def _check_camera(model: mujoco.MjModel, camera: str, width: int, height: int) -> None:
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    if camera not in names:
        raise ValueError(f"unknown camera {camera!r}: choose one of {', '.join(names)}")
    most = model.vis.global_.offwidth, model.vis.global_.offheight
    for name, value, limit in (("width", width, most[0]), ("height", height, most[1])):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= limit:
            raise ValueError(
                f"{name} must be an integer from 1 to {limit} (the scene's offscreen buffer, "
                f"mjcf/scene.xml), got {value!r}"
            )
