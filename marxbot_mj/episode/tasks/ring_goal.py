"""Task 2 (paper): reach a goal pose drawn in the ring around the station."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from marxbot_mj.episode.tasks.base import Task, finite_goal, register
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_distance


@dataclass(frozen=True)
class RingGoal(Task):
    radii: tuple[float, float] = C.RING_GOAL_RADII  # m from the station's centre

    def sample_goal(self, random: np.random.RandomState) -> np.ndarray:
        r_min, r_max = self.radii
        radius = math.sqrt(random.uniform(r_min**2, r_max**2))
        bearing = random.uniform(-math.pi, math.pi)
        heading = random.uniform(-math.pi, math.pi)
        return np.array([radius * math.cos(bearing), radius * math.sin(bearing), heading])

    def check_goal(self, goal: Sequence[float]) -> np.ndarray:
        """Goals lie in the ring round the station (where a robot at the goal is clear of it)."""
        goal = finite_goal(goal)
        radius, (r_min, r_max) = float(np.hypot(goal[0], goal[1])), self.radii
        clearance = float(station_distance(goal[:2])) - C.ROBOT_RADIUS
        if clearance < 0:
            raise ValueError(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) is inside the station: a robot there would "
                f"overlap it by {-clearance * 1000:.1f} mm; Task 2's goals lie {r_min}-{r_max} m "
                "from the station's centre"
            )
        if not r_min - 1e-9 <= radius <= r_max + 1e-9:
            raise ValueError(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) is {radius:.3f} m from the station's "
                f"centre, outside Task 2's ring ({r_min}-{r_max} m), where the expert and the "
                "networks were made for"
            )
        return goal

    @property
    def goal_bound(self) -> float:
        return self.radii[1]


TASK = register(
    RingGoal(
        name="ring_goal",
        help="reach a goal drawn in the ring around the station (Task 2)",
        description="drive the robot to the goal pose in the ring around the station",
        gym_id="marxbot_mj/RingGoal-v0",
        docking=False,
        goal_conditioned=True,
    )
)
