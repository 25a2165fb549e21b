"""What a task is, and the registry of tasks by name (as dm_control's `SUITE`).

A task says what a run aims for: how its goal is drawn and which goals it accepts, whether the
goal differs from run to run (so a network must be shown it), whether the goal is the docking
pose in the station's cavity (the experts' settings follow from that), its Gymnasium id and the
words that describe it. Product code asks the task; it never compares a task's name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from marxbot_mj.registry import Registry


@dataclass(frozen=True)
class Task:
    name: str
    help: str  # one line for `--task`'s help
    description: str  # a sentence for exports (LeRobot's task text)
    gym_id: str  # registered with Gymnasium by `marxbot_mj.gym`
    docking: bool  # the goal is the docking pose in the cavity (the experts' settings)
    goal_conditioned: bool  # the goal differs from run to run: a network must see it

    def sample_goal(self, random: np.random.RandomState) -> np.ndarray:
        """(3,) goal pose (x, y, yaw) of a run, drawn from the run's own stream."""
        raise NotImplementedError

    def scaled_goal(self, goal: np.ndarray, scale: float) -> np.ndarray:
        """(3,) the goal drawn for the reference station, at the station scaled by `scale` about
        its origin (`--station-scale`): unchanged unless the task says otherwise."""
        return goal

    def check_goal(self, goal: Sequence[float]) -> np.ndarray:
        """`goal` (x, y, yaw) as an array if the task can aim at it, else a ValueError saying
        why and what to do instead."""
        raise NotImplementedError

    @property
    def goal_bound(self) -> float:
        """|x|, |y| (m) that no goal of the task exceeds (the observation space's bound)."""
        raise NotImplementedError


def finite_goal(goal: Sequence[float]) -> np.ndarray:
    goal = np.asarray(goal, dtype=np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"a goal is a finite (x, y, yaw), got {goal.tolist()}")
    return goal


def _check(task: Task) -> None:
    if not isinstance(task, Task):
        raise ValueError(f"a task must be a Task, got {task!r}")


TASKS: Registry[Task] = Registry("task", _check)
register, unregister, get, names = TASKS.register, TASKS.unregister, TASKS.get, TASKS.names


def by_gym_id(gym_id: str) -> Task:
    for task in TASKS:
        if task.gym_id == gym_id:
            return task
    ids = ", ".join(t.gym_id for t in TASKS)
    raise ValueError(f"unknown environment id {gym_id!r}: choose one of {ids}")


def goal_bound() -> float:
    """|x|, |y| of every goal of every registered task: one bound for all, so that a policy's
    observation space is the same on any task."""
    return max(task.goal_bound for task in TASKS)
