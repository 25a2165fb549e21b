"""The near-goal law of the 'smooth' expert: a goal-frame law that stops inside the tolerance.

Pure numpy, vectorised over N runs, SI units. Why it exists, how it was tuned and what it
measures: docs/EXPERT.md, "Part 1".

Goal frame: x along the goal heading (x > 0: the robot is past the goal), y to its left,
th = robot yaw - goal yaw. The robot drives to a target on the goal's axis, (x_t, 0): the goal
itself (x_t = 0), or a back-off point behind it (x_t < 0) when it has stalled beside the goal.

* v = v_max tanh(k_x u / v_max), u = the signed distance to the target along the robot's
  heading: forward or backward with no gear to flip, and v -> 0 continuously at the target.
* th_ref = -tanh(v / v_steer) atan(y / L): while moving the heading leans towards the axis
  (pure pursuit of a point L ahead on it, either way of travel); as v -> 0 it relaxes to the
  goal heading, so the robot ends aligned.
* omega = -omega_max tanh(k_heading (th - th_ref) / omega_max): bounded, smooth, and
  proportional to the error near the goal (no spin on mm offsets, unlike Park-Kuipers at r -> 0,
  whose omega there does not shrink with r).
* Inside the inner tolerance (stop_position, stop_heading) the command is exactly zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from marxbot_mj.fields import validate
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import wrap_angle

__all__ = [
    "NearGoalConfig",
    "goal_frame",
    "near_goal_law",
    "inside_stop",
    "in_corridor",
    "backoff_distance",
]


@dataclass(frozen=True)
class NearGoalConfig:
    """Parameters of the near-goal law and of when it is used (docs/EXPERT.md, Part 1)."""

    radius_in: float = 0.05  # m: use the law from this distance to the goal ...
    radius_out: float = 0.12  # m: ... until the robot is this far (covers the back-off)
    heading_in: float = math.radians(60)  # and |th| below this on entry ...
    heading_out: float = math.radians(80)  # ... until |th| exceeds this
    k_x: float = 2.0  # 1/s; = Park-Kuipers k3, so v is continuous at the hand-over
    v_max: float = 0.10  # m/s
    k_heading: float = 5.0  # 1/s
    omega_max: float = 1.5  # rad/s
    lateral_length: float = 0.01  # m: L, the pursuit look-ahead on the axis
    steer_speed: float = 0.01  # m/s: below this speed the heading relaxes to the goal's
    stop_position: float = 0.6 * C.GOAL_POSITION_TOLERANCE  # m: zero command inside ...
    stop_heading: float = 0.6 * C.GOAL_HEADING_TOLERANCE  # rad: ... both of these
    stall_distance: float = 0.001  # m: |u| below this counts as arrived at the target ...
    stall_lateral: float = 0.9 * C.GOAL_POSITION_TOLERANCE  # m: ... stalled if |y| is above
    backoff: float = 0.03  # m: back-off point behind the goal: backoff + backoff_gain |y| ...
    backoff_gain: float = 2.0
    backoff_max: float = 0.08  # m: ... at most this
    backoff_speed: float = 0.04  # m/s, at most, backing off (the label jumps by this much)
    # A corridor past the goal along its axis (Task 1: into the cavity, where the arms leave
    # 1.5 cm each side): there the law is used whatever the heading, leans at most
    # corridor_lean, and turns on the spot (a disc) until within corridor_align of its lean.
    corridor_start: float = 0.0  # m past the goal where the corridor begins ...
    corridor: float = 0.0  # m past the goal: ... and ends; 0: none
    corridor_half_width: float = 0.02  # m
    corridor_lean: float = math.radians(2)
    corridor_align: float = math.radians(5)

    def __post_init__(self) -> None:
        zero_allowed = ("backoff_gain", "corridor", "corridor_start")
        rules = {f.name: {"low" if f.name in zero_allowed else "above": 0} for f in fields(self)}
        validate(self, owner="NearGoalConfig.", rules=rules)
        if not self.radius_in < self.radius_out or not self.heading_in < self.heading_out:
            raise ValueError("NearGoalConfig: the *_in bounds must be below the *_out bounds")
        if not self.backoff <= self.backoff_max < self.radius_out:
            raise ValueError("NearGoalConfig: need backoff <= backoff_max < radius_out")


def goal_frame(
    robot_pose: np.ndarray, goal_pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, th), (N,) each, of robots (N, 3) in the frames of their goals (N, 3)."""
    c, s = np.cos(goal_pose[:, 2]), np.sin(goal_pose[:, 2])
    dx, dy = robot_pose[:, 0] - goal_pose[:, 0], robot_pose[:, 1] - goal_pose[:, 1]
    return (
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(robot_pose[:, 2] - goal_pose[:, 2], include_pi=True),
    )


def distance_along_heading(
    x: np.ndarray, y: np.ndarray, th: np.ndarray, target_x: np.ndarray | float
) -> np.ndarray:
    """(N,) signed distance from the robot to the target (target_x, 0), along its heading."""
    return (target_x - x) * np.cos(th) - y * np.sin(th)


def near_goal_law(
    x: np.ndarray,
    y: np.ndarray,
    th: np.ndarray,
    target_x: np.ndarray | float,
    config: NearGoalConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """(v, omega), (N,) each: the law towards (target_x, 0), zero inside the stop tolerance.

    Continuous in the pose everywhere except where th wraps at +-pi and at the stop zone's edge
    (where the command is already below k_x * stop_position = 1.2 mm/s).
    """
    c = config
    u = distance_along_heading(x, y, th, target_x)
    v_max = np.where(np.asarray(target_x) < 0, c.backoff_speed, c.v_max)
    v = v_max * np.tanh(c.k_x * u / v_max)
    th_ref = -np.tanh(v / c.steer_speed) * np.arctan(y / c.lateral_length)
    corridor = in_corridor(x, y, config)
    lean = np.clip(th_ref, -c.corridor_lean, c.corridor_lean)
    th_ref = np.where(corridor, lean, th_ref)
    error = wrap_angle(th - th_ref, include_pi=True)
    gate = np.clip(2.0 - np.abs(error) / c.corridor_align, 0.0, 1.0)  # 1 within align, 0 at 2x
    v = np.where(corridor, v * gate, v)
    omega = -c.omega_max * np.tanh(c.k_heading * error / c.omega_max)
    stop = inside_stop(x, y, th, config) & (np.asarray(target_x) == 0)
    return np.where(stop, 0.0, v), np.where(stop, 0.0, omega)


def in_corridor(x: np.ndarray, y: np.ndarray, config: NearGoalConfig) -> np.ndarray:
    """(N,) bool: in the corridor past the goal (never, where config.corridor is 0)."""
    c = config
    return (x > c.corridor_start) & (x < c.corridor) & (np.abs(y) < c.corridor_half_width)


def inside_stop(x: np.ndarray, y: np.ndarray, th: np.ndarray, config: NearGoalConfig) -> np.ndarray:
    """(N,) bool: inside the inner tolerance, where the law commands zero."""
    return (np.hypot(x, y) < config.stop_position) & (np.abs(th) < config.stop_heading)


def backoff_distance(y: np.ndarray, config: NearGoalConfig) -> np.ndarray:
    """(N,) m behind the goal to back off to from lateral offset y: far enough that the pursuit
    removes the offset on the way back (its decay length is ~lateral_length)."""
    return np.minimum(config.backoff + config.backoff_gain * np.abs(y), config.backoff_max)
