"""Planar pose geometry shared by the task, the expert and the metrics (pure numpy).

A pose is (x, y, yaw) in the station (= world) frame: metres and radians, yaw counter-clockwise
from +x. Arrays of poses are (..., 3).
"""

from __future__ import annotations

import numpy as np

from marxbot_mj.world import constants as C


def wrap_angle(angle: np.ndarray | float, *, include_pi: bool = False) -> np.ndarray:
    """Angles wrapped into [-pi, pi), or into (-pi, pi] with `include_pi`.

    The two intervals use different float arithmetic (they differ in the last bit for about a
    sixth of all angles); each caller keeps the one its results were made with, so datasets stay
    bit-identical: the task and metrics use [-pi, pi), the expert's polar state (-pi, pi].
    """
    a = np.asarray(angle, dtype=np.float64)
    if include_pi:
        return np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return (a + np.pi) % (2 * np.pi) - np.pi


def yaw_from_quat(quat: np.ndarray) -> np.ndarray:
    """Heading (rad) of (..., 4) MuJoCo quaternions (w, x, y, z) of a body kept level."""
    w, x, y, z = np.moveaxis(np.asarray(quat), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def pose_errors(pose: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and absolute heading error (rad) of (..., 3) poses from their goals."""
    pose, goal = np.asarray(pose), np.asarray(goal)
    position = np.hypot(pose[..., 0] - goal[..., 0], pose[..., 1] - goal[..., 1])
    heading = np.abs(wrap_angle(pose[..., 2] - goal[..., 2]))
    return position, heading


def goal_reached(position_error: np.ndarray, heading_error: np.ndarray) -> np.ndarray:
    """Within the paper's tolerance: 1 mm and 0.5 degrees."""
    return (np.asarray(position_error) < C.GOAL_POSITION_TOLERANCE) & (
        np.asarray(heading_error) < C.GOAL_HEADING_TOLERANCE
    )


def docked(position_error: np.ndarray, heading_error: np.ndarray) -> np.ndarray:
    """Within the docking tolerance: 2 cm and 5 degrees."""
    return (np.asarray(position_error) < C.DOCKING_POSITION_TOLERANCE) & (
        np.asarray(heading_error) < C.DOCKING_HEADING_TOLERANCE
    )
