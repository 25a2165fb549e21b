"""dm_control tasks: drive the marXbot to a pose relative to the docking station.

`load(task, station=..., seed=...)` returns a dm_env Environment. Observations:

* ``scan_distance`` (180,) float32, m; ``scan_colour`` (180, 3) uint8, RGB (see scanner.py)
* ``goal`` (4,) float32: goal (x, y, cos yaw, sin yaw) in the station frame
* ``privileged_robot_pose`` (3,) float64: the true (x, y, yaw), for the expert and for metrics

The action is (left, right) rim speed in m/s, bounded to +-0.30.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from marxbot_mj import constants as C
from marxbot_mj.model import check_station
from marxbot_mj.physics import Physics, wrap_angle

TASKS = ("fixed_goal", "ring_goal")


def station_distance(xy: np.ndarray) -> np.ndarray:
    """(...,) distance (m) from points (..., 2) to the nearest station box (0 inside one)."""
    xy = np.asarray(xy, dtype=np.float64)
    distances = []
    for x0, x1, y0, y1 in C.STATION_BOXES:
        dx = np.maximum(np.maximum(x0 - xy[..., 0], xy[..., 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - xy[..., 1], xy[..., 1] - y1), 0.0)
        distances.append(np.hypot(dx, dy))
    return np.min(distances, axis=0)


def sample_goal(task: str, random: np.random.RandomState) -> np.ndarray:
    """(3,) goal pose for the task: the fixed docking pose, or one drawn in the Task 2 ring."""
    if task == "fixed_goal":
        return np.array(C.FIXED_GOAL)
    r_min, r_max = C.RING_GOAL_RADII
    radius = math.sqrt(random.uniform(r_min**2, r_max**2))
    bearing = random.uniform(-math.pi, math.pi)
    heading = random.uniform(-math.pi, math.pi)
    return np.array([radius * math.cos(bearing), radius * math.sin(bearing), heading])


def sample_initial_pose(goal: np.ndarray, random: np.random.RandomState) -> np.ndarray:
    """(3,) pose uniform over the 1.8 m disc around the goal, heading uniform, clear of the
    station by 1 cm (the original did not reject overlaps; we do)."""
    while True:
        radius = C.INITIAL_RADIUS * math.sqrt(random.uniform())
        bearing = random.uniform(0.0, 2 * math.pi)
        xy = goal[:2] + radius * np.array([math.cos(bearing), math.sin(bearing)])
        heading = random.uniform(0.0, 2 * math.pi)
        if station_distance(xy) >= C.ROBOT_RADIUS + C.STATION_CLEARANCE:
            return np.array([xy[0], xy[1], float(wrap_angle(heading))])


def goal_observation(goal_pose: np.ndarray) -> np.ndarray:
    """(..., 4) float32 (x, y, cos yaw, sin yaw): no wrap-around jump, unlike the raw yaw."""
    goal_pose = np.asarray(goal_pose)
    return np.stack(
        [
            goal_pose[..., 0],
            goal_pose[..., 1],
            np.cos(goal_pose[..., 2]),
            np.sin(goal_pose[..., 2]),
        ],
        axis=-1,
    ).astype(np.float32)


def pose_errors(pose: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and absolute heading error (rad) of (..., 3) poses."""
    pose, goal = np.asarray(pose), np.asarray(goal)
    position = np.hypot(pose[..., 0] - goal[..., 0], pose[..., 1] - goal[..., 1])
    heading = np.abs(wrap_angle(pose[..., 2] - goal[..., 2]))
    return position, heading


def goal_reached(position_error, heading_error) -> np.ndarray:
    return (np.asarray(position_error) < C.GOAL_POSITION_TOLERANCE) & (
        np.asarray(heading_error) < C.GOAL_HEADING_TOLERANCE
    )


@dataclass(frozen=True)
class TaskOptions:
    wheel_noise: float = 0.0  # fraction; Enki's multiplicative uniform noise is 0.02 (optional)

    def __post_init__(self) -> None:
        if isinstance(self.wheel_noise, bool) or not isinstance(self.wheel_noise, int | float):
            raise ValueError(f"wheel_noise must be a number in [0, 1), got {self.wheel_noise!r}")
        if not 0.0 <= self.wheel_noise < 1.0:
            raise ValueError(f"wheel_noise must be in [0, 1), got {self.wheel_noise}")


class DockingTask(base.Task):
    """Reach a goal pose relative to the station; ends 10 control steps after reaching it."""

    def __init__(self, task: str, options: TaskOptions, random=None):
        super().__init__(random=random)
        self.task = task
        self.options = options
        self.goal = np.array(C.FIXED_GOAL)
        self.steps_since_goal: int | None = None
        self._expert = None

    def initialize_episode(self, physics: Physics) -> None:
        self.goal = sample_goal(self.task, self.random)
        pose = sample_initial_pose(self.goal, self.random)
        physics.set_robot_pose(*pose)
        self.steps_since_goal = None
        self._expert = None  # its reverse-gear state belongs to one episode

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        return specs.BoundedArray(
            (2,), np.float64, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED, name="left_right_rim_speed"
        )

    def observation_spec(self, physics: Physics) -> collections.OrderedDict:
        return collections.OrderedDict(
            scan_distance=specs.Array((C.SCAN_RAYS,), np.float32, "scan_distance"),
            scan_colour=specs.Array((C.SCAN_RAYS, 3), np.uint8, "scan_colour"),
            goal=specs.Array((4,), np.float32, "goal"),
            privileged_robot_pose=specs.Array((3,), np.float64, "privileged_robot_pose"),
        )

    def before_step(self, action, physics: Physics) -> None:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (2,):
            raise ValueError(
                f"action must have shape (2,) (left, right in m/s), got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        action = np.clip(action, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
        if self.options.wheel_noise:
            action = action * (1 + self.random.uniform(-1, 1, 2) * self.options.wheel_noise)
        physics.set_control(action)

    def after_step(self, physics: Physics) -> None:
        if self.steps_since_goal is not None:
            self.steps_since_goal += 1
        elif goal_reached(*pose_errors(physics.robot_pose(), self.goal)):
            self.steps_since_goal = 0

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        distance, colour = physics.scan()
        return collections.OrderedDict(
            scan_distance=distance,
            scan_colour=colour,
            goal=goal_observation(self.goal),
            privileged_robot_pose=physics.robot_pose(),
        )

    def get_reward(self, physics: Physics) -> float:
        """In [0, 1]: 1 at the goal, falling with distance (10 cm scale) and heading error."""
        position, heading = pose_errors(physics.robot_pose(), self.goal)
        return float(np.exp(-position / 0.1) * (1 + np.cos(heading)) / 2)

    def get_termination(self, physics: Physics) -> float | None:
        if self.steps_since_goal is not None and self.steps_since_goal >= C.STEPS_AFTER_GOAL:
            return 0.0
        return None

    def expert_action(self, physics: Physics) -> np.ndarray:
        """The omniscient Park-Kuipers expert's clamped wheel command for the current state."""
        from marxbot_mj.expert import Expert, ExpertConfig

        if self._expert is None:
            self._expert = Expert(ExpertConfig(reverse_gear=self.task == "fixed_goal"))
            self._expert.reset(1)
        _, clamped = self._expert(physics.robot_pose()[None], self.goal[None])
        return clamped[0]


def load(
    task: str = "fixed_goal", *, station: str = "mono", seed: int | None = None, **options
) -> control.Environment:
    """The task as a dm_env Environment: 0.1 s control step, 200-step limit."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}: choose one of {', '.join(TASKS)}")
    check_station(station)
    known = TaskOptions.__dataclass_fields__
    unknown = set(options) - set(known)
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}: known options are {sorted(known)}")
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
    ):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    physics = Physics.load(station)
    return control.Environment(
        physics,
        DockingTask(task, TaskOptions(**options), random=seed),
        time_limit=C.EPISODE_STEPS * C.CONTROL_TIMESTEP,
        control_timestep=C.CONTROL_TIMESTEP,
    )
