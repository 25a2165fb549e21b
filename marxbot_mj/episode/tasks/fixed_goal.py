"""Task 1 (paper): dock at the station, at the fixed pose facing into its cavity."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from marxbot_mj.episode.tasks.base import Task, finite_goal, register
from marxbot_mj.world import constants as C


@dataclass(frozen=True)
class FixedGoal(Task):
    goal: tuple[float, float, float] = C.FIXED_GOAL

    def sample_goal(self, random: np.random.RandomState) -> np.ndarray:
        return np.array(self.goal)

    def scaled_goal(self, goal: np.ndarray, scale: float) -> np.ndarray:
        """The paper's docking pose puts the robot's rim on the station's bounding circle, which
        scales with the station: the goal moves out (in) along its bearing with it."""
        distance = math.hypot(*goal[:2])
        moved = (distance - C.ROBOT_RADIUS) * scale + C.ROBOT_RADIUS
        return np.array([*(np.asarray(goal[:2]) * moved / distance), goal[2]])

    def check_goal(self, goal: Sequence[float]) -> np.ndarray:
        finite_goal(goal)
        raise ValueError(
            f"the {self.name} task's goal is fixed at {tuple(round(v, 4) for v in self.goal)}; "
            "choose your own goal with the ring_goal task"
        )

    @property
    def goal_bound(self) -> float:
        return math.hypot(*self.goal[:2])


TASK = register(
    FixedGoal(
        name="fixed_goal",
        help="dock at the station (Task 1)",
        description="dock the robot at the station",
        gym_id="marxbot_mj/FixedGoal-v0",
        docking=True,
        goal_conditioned=False,
    )
)
