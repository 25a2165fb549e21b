"""What the single and the vector environments share: ids, options, spaces and the info keys.

Both are the episode of `episode.py`: the single env plays it through the dm_env task, the
vector env through the batched runner, and the two agree to the bit (tests/test_gym_vector.py).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any

import numpy as np
from gymnasium import spaces
from shimmy.utils.dm_env import dm_spec2gym_space

from marxbot_mj.episode import rules as E
from marxbot_mj.episode import tasks
from marxbot_mj.episode.environment import DockingTask
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import docked, goal_reached, pose_errors

# Gymnasium id -> task name, one per task of the registry when this module was imported.
ENV_IDS = {tasks.get(name).gym_id: name for name in tasks.names()}
PRIVILEGED = "privileged_robot_pose"
POLICY_KEYS = ("goal", "scan_colour", "scan_distance")  # what a policy sees by default
# The other fields of EpisodeConfig, taken as keyword arguments by both envs.
EPISODE_OPTIONS = tuple(f for f in E.EpisodeConfig.__dataclass_fields__ if f != "task")
INFO_KEYS = (
    "is_success",  # within 2 cm and 5 deg of the goal (the docking tolerance, closed_loop.py)
    "is_success_strict",  # within 1 mm and 0.5 deg (the paper's tolerance: the goal is reached)
    "position_error",  # m, from the goal
    "heading_error",  # rad, absolute, from the goal
    "expert_action",  # (2,) the omniscient expert's clamped command here: a DAgger label
    PRIVILEGED,  # (3,) the true (x, y, yaw)
    "goal_pose",  # (3,) the goal (x, y, yaw)
)


def check_options(options: dict[str, Any], known: Iterable[str], where: str) -> None:
    """Refuse keyword arguments that `where` does not take, naming the known ones."""
    known = sorted(known)
    for name in options:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(
                f"{where} got an unknown option {name!r}{hint}: it takes {', '.join(known)}"
            )


def check_seed(seed: object) -> None:
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
    ):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")


def check_privileged(privileged: object) -> bool:
    if not isinstance(privileged, bool | np.bool_):
        raise ValueError(f"privileged must be True or False, got {privileged!r}")
    return bool(privileged)


def task_spaces(config: E.EpisodeConfig) -> tuple[spaces.Dict, spaces.Box]:
    """All four observations' space and the action space, converted by Shimmy from the dm_env
    task's bounded specs (the specs need no physics), as the single env converts them."""
    task = DockingTask(config, seed=0)
    return dm_spec2gym_space(task.observation_spec(None)), dm_spec2gym_space(task.action_spec(None))


def policy_space(observation_space: spaces.Dict, privileged: bool) -> spaces.Dict:
    """The observations a policy gets: the privileged pose only when asked for."""
    keys = (*POLICY_KEYS, PRIVILEGED) if privileged else POLICY_KEYS
    return spaces.Dict({key: observation_space[key] for key in keys})


def infos(pose: np.ndarray, goal_pose: np.ndarray, expert_action: np.ndarray) -> dict[str, Any]:
    """The info values of (N,) states: (N,) arrays, (N, 2) and (N, 3) ones; all new arrays."""
    position, heading = pose_errors(pose, goal_pose)
    return {
        "is_success": docked(position, heading),
        "is_success_strict": goal_reached(position, heading),
        "position_error": position,
        "heading_error": heading,
        "expert_action": np.array(expert_action, dtype=np.float64),
        PRIVILEGED: np.array(pose, dtype=np.float64),
        "goal_pose": np.array(goal_pose, dtype=np.float64),
    }


def reward(info: dict[str, Any]) -> np.ndarray:
    """The dm_env task's reward, from the same pose errors."""
    return E.reward(info["position_error"], info["heading_error"])


def single(info: dict[str, Any]) -> dict[str, Any]:
    """The info of one state from a batch of one, with Python bools and floats for scalars, so
    that Gymnasium's vector envs batch them into bool and float64 arrays."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        value = value[0]
        if isinstance(value, np.bool_):
            out[key] = bool(value)
        elif isinstance(value, np.floating):
            out[key] = float(value)
        else:
            out[key] = value
    return out


RENDER_FPS = round(1 / C.CONTROL_TIMESTEP)  # one frame a control step: 10
