"""Exact kinematic unicycle: the planner's roll-outs, the expert's tests and its reference
statistics (`tools/unicycle_study.py`, the figures quoted in docs/EXPERT.md).

No physics and no station contact: the robot is a point with a heading that follows the clamped
wheel speeds exactly (a constant-curvature arc per control step).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from marxbot_mj.expert.law import Expert
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import goal_reached as within_tolerance
from marxbot_mj.world.geometry import pose_errors, wrap_angle
from marxbot_mj.world.stations import station_distance

__all__ = [
    "TASK1_GOAL",
    "simulate",
    "sample_task1_initial_poses",
    "sample_disc_poses",
    "arc_step",
]

TASK1_GOAL = np.array(C.FIXED_GOAL)  # docs/PAPER.md, Task 1: facing into the station


def arc_step(pose: np.ndarray, wheels: np.ndarray, axle: float, dt: float) -> np.ndarray:
    """Pose after holding wheel speeds for `dt` seconds, integrated exactly.

    Args:
        pose: (N, 3) (x, y, yaw).
        wheels: (N, 2) (left, right) rim speeds, m/s.
        axle: distance between the wheels, m.
        dt: hold time, s.

    Returns:
        (N, 3) new pose; the yaw is wrapped into (-pi, pi].
    """
    v = 0.5 * (wheels[:, 0] + wheels[:, 1])
    omega = (wheels[:, 1] - wheels[:, 0]) / axle
    yaw = pose[:, 2]
    turn = omega * dt
    # chord = v*dt * sinc(turn/2), along the mean heading: exact, and smooth as turn -> 0.
    chord = v * dt * np.sinc(turn / (2.0 * np.pi))
    mid = yaw + 0.5 * turn
    out = np.empty_like(pose)
    out[:, 0] = pose[:, 0] + chord * np.cos(mid)
    out[:, 1] = pose[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angle(yaw + turn, include_pi=True)
    return out


def goal_reached(pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(N,) bool: within the paper's tolerance (1 mm, 0.5 deg), as the episode judges it."""
    return within_tolerance(*pose_errors(pose, goal))


def simulate(
    initial_poses: np.ndarray,
    goal_poses: np.ndarray,
    expert: Expert,
    steps: int = 200,
    dt: float = 0.1,
    substeps: int = 1,
    *,
    axle: float | None = None,
    motor: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Close the loop between the expert and an exact unicycle.

    The expert is reset and then queried once per control step; its clamped wheel speeds are
    held for `dt`. The arc is exact, so `substeps` (equal sub-arcs per step) changes the result
    only by rounding; it exists to check that claim.

    Args:
        initial_poses: (N, 3) start poses.
        goal_poses: (N, 3) or (3,) goal poses.
        expert: the controller (reset here to N runs).
        steps: control steps.
        dt: control period, s.
        substeps: sub-arcs per control step.
        axle: the robot's wheel distance (default: the expert's); a different value models a
            controller that assumes the wrong axle (the original's L-instead-of-L/2 bug).
        motor: optional map (raw (N, 2), clamped (N, 2)) -> applied (N, 2) wheel speeds; the
            default applies the expert's clamped speeds.

    Returns:
        dict with
        "poses": (N, steps + 1, 3), poses[:, 0] is the start;
        "raw", "wheels": (N, steps, 2) raw and applied wheel speeds;
        "v", "omega": (N, steps) applied linear and angular velocity;
        "reverse": (N, steps) bool, the gear of each step;
        "reached_step": (N,) int, first t with poses[:, t] within 1 mm / 0.5 deg of the goal,
        -1 if never.
    """
    pose = np.array(initial_poses, dtype=float)
    if pose.ndim != 2 or pose.shape[1] != 3:
        raise ValueError(f"initial_poses must have shape (N, 3), got {pose.shape}")
    n = pose.shape[0]
    goal = np.broadcast_to(np.asarray(goal_poses, dtype=float), (n, 3))
    if steps < 0 or substeps < 1 or not dt > 0:
        raise ValueError("need steps >= 0, substeps >= 1 and dt > 0")
    axle = expert.config.axle if axle is None else float(axle)
    expert.reset(n)
    poses = np.empty((n, steps + 1, 3))
    raws = np.empty((n, steps, 2))
    applied = np.empty((n, steps, 2))
    gears = np.empty((n, steps), dtype=bool)
    poses[:, 0] = pose
    reached = np.where(goal_reached(pose, goal), 0, -1)
    for t in range(steps):
        raw, clamped = expert(pose, goal)
        wheels = clamped if motor is None else motor(raw, clamped)
        for _ in range(substeps):
            pose = arc_step(pose, wheels, axle, dt / substeps)
        poses[:, t + 1] = pose
        raws[:, t] = raw
        applied[:, t] = wheels
        gears[:, t] = expert.reverse
        reached = np.where((reached < 0) & goal_reached(pose, goal), t + 1, reached)
    return {
        "poses": poses,
        "raw": raws,
        "wheels": applied,
        "v": 0.5 * (applied[..., 0] + applied[..., 1]),
        "omega": (applied[..., 1] - applied[..., 0]) / axle,
        "reverse": gears,
        "reached_step": reached,
    }


def sample_task1_initial_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) Task 1 start poses: uniform over the 1.8 m disc around the goal position.

    r = 1.8 sqrt(U), bearing and heading uniform in [0, 2pi); poses whose robot disc
    (0.085 m) comes closer than 1 cm to a station box are rejected and redrawn.
    """
    return sample_disc_poses(rng, n, C.INITIAL_RADIUS)


def sample_disc_poses(
    rng: np.random.Generator, n: int, radius: float, centre: np.ndarray | None = None
) -> np.ndarray:
    """(n, 3) poses uniform over a disc (default: around the Task 1 goal), station-rejected."""
    c = TASK1_GOAL[:2] if centre is None else np.asarray(centre, dtype=float)
    out = np.empty((0, 3))
    while out.shape[0] < n:
        m = 2 * (n - out.shape[0]) + 16
        rad = radius * np.sqrt(rng.uniform(size=m))
        bearing = rng.uniform(0.0, 2.0 * np.pi, size=m)
        heading = rng.uniform(0.0, 2.0 * np.pi, size=m)
        cand = np.stack(
            [c[0] + rad * np.cos(bearing), c[1] + rad * np.sin(bearing), heading], axis=-1
        )
        keep = station_distance(cand[:, :2]) >= C.ROBOT_RADIUS + C.STATION_CLEARANCE
        out = np.concatenate([out, cand[keep]])
    return out[:n]
