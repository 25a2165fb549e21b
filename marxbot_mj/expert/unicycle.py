"""Exact kinematic unicycle for testing the expert and for its reference statistics.

No physics and no station contact: the robot is a point with a heading that follows the clamped
wheel speeds exactly (a constant-curvature arc per control step). Run
`python -m marxbot_mj.expert.unicycle` for the figures quoted in docs/EXPERT.md.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert, unicycle_command, wheel_speeds
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import goal_reached as within_tolerance
from marxbot_mj.world.geometry import pose_errors, wrap_angle
from marxbot_mj.world.stations import station_distance

__all__ = [
    "TASK1_GOAL",
    "simulate",
    "sample_task1_initial_poses",
    "sample_disc_poses",
    "hysteresis_sweep",
    "arc_step",
    "reference_statistics",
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


def hysteresis_sweep(
    n: int = 20000,
    seed: int = 1,
    radius: float = 0.15,
    values: tuple[float, ...] = (0.0, 0.001, 0.005, 0.01, 0.02, 0.05, 0.1),
) -> dict[float, tuple[int, int]]:
    """Print and return {hysteresis: (misses in 200 steps, runs with > 4 gear switches)}.

    Starts: uniform over the `radius` disc around the Task 1 goal, station-rejected; this is
    where the every-step re-check chatters.
    """
    starts = sample_disc_poses(np.random.default_rng(seed), n, radius)
    print(f"{n} starts within {radius} m of the Task 1 goal, seed {seed}, 200 steps")
    out = {}
    for h in values:
        res = simulate(starts, TASK1_GOAL, Expert(ExpertConfig(hysteresis=h)), steps=200)
        k = res["reached_step"]
        switches = (np.diff(res["reverse"].astype(int), axis=1) != 0).sum(axis=1)
        out[h] = (int((k < 0).sum()), int((switches > 4).sum()))
        print(
            f"hysteresis {h:6.3f} m: {out[h][0]:5d} misses, {out[h][1]:5d} runs with > 4 gear "
            f"switches, median {np.median(k[k >= 0]):.0f} steps, max {k.max()}"
        )
    return out


def _per_wheel_clip(limit: float) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A motor map that clips each wheel on its own (as a motor limit does): bends the path."""
    return lambda raw, clamped: np.clip(raw, -limit, limit)


class _ClampFirstExpert(Expert):
    """The original code's order: v = min(v_max, k3 r) / (1 + beta |kappa|^lam)."""

    def __call__(self, robot_pose, goal_pose, active=None):  # type: ignore[no-untyped-def]
        super().__call__(robot_pose, goal_pose, active)  # updates the gear
        v, omega = unicycle_command(
            robot_pose, goal_pose, self.config, self.reverse, _clamp_before_division=True
        )
        return wheel_speeds(v, omega, self.config)


def _summary(name: str, res: dict[str, np.ndarray], steps: int) -> dict[str, float]:
    k = res["reached_step"]
    ok = k >= 0
    poses = res["poses"]
    touch = (station_distance(poses[..., :2]) < C.ROBOT_RADIUS).any(axis=1)
    switches = np.diff(res["reverse"].astype(int), axis=1) != 0
    row = {
        "reached": float(ok.mean()),
        "misses": int((~ok).sum()),
        "median": float(np.median(k[ok])) if ok.any() else float("nan"),
        "max": int(k[ok].max()) if ok.any() else -1,
        "through_station": float(touch.mean()),
        "reverse_runs": float(res["reverse"].any(axis=1).mean()),
        "chatter_runs": int((switches.sum(axis=1) > 4).sum()),
    }
    print(
        f"{name:<40} reached {100 * row['reached']:6.2f} % ({row['misses']:3d} misses)  "
        f"median {row['median']:5.1f}  max {row['max']:4d}  "
        f"through station {100 * row['through_station']:4.1f} %  "
        f"reverse {100 * row['reverse_runs']:4.1f} %  >4 gear switches {row['chatter_runs']}"
    )
    return row


def reference_statistics(
    n: int = 4000, seed: int = 0, steps: int = 200, hysteresis: float | None = None
) -> dict[str, dict[str, float]]:
    """Print and return the expert's Task 1 statistics on the unicycle, ours and variants.

    Variants change one thing each: the paper's every-step gear re-check (hysteresis 0),
    the original code's v-clamp order, its L-instead-of-L/2 turn rate, a per-wheel clip instead
    of the curvature-keeping clamp, and beta = 0.4 taken in metres instead of centimetres.
    """
    rng = np.random.default_rng(seed)
    starts = sample_task1_initial_poses(rng, n)
    ours = ExpertConfig() if hysteresis is None else ExpertConfig(hysteresis=hysteresis)
    print(
        f"{n} Task 1 starts, seed {seed}, {steps} steps of 0.1 s, exact unicycle, "
        f"tolerance 1 mm / 0.5 deg; ours: hysteresis {ours.hysteresis} m"
    )
    out = {}

    def run(name: str, expert: Expert, n_steps: int = steps, **kw: object) -> None:
        res = simulate(starts, TASK1_GOAL, expert, steps=n_steps, **kw)  # type: ignore[arg-type]
        out[name] = _summary(name, res, n_steps)

    run("ours", Expert(ours))
    run("ours, 300 steps", Expert(ours), n_steps=300)
    no_hyst = dataclasses.replace(ours, hysteresis=0.0)
    run("paper gear re-check (hysteresis 0)", Expert(no_hyst))
    run("hysteresis 0, 300 steps", Expert(no_hyst), n_steps=300)
    run("original v order: min(v_max, k3 r)/(..)", _ClampFirstExpert(ours))
    # The original's wheels were v -/+ omega*L: the same as a controller that believes the axle
    # is 2L driving a robot whose axle is L.
    run(
        "original turn rate 2*omega (L for L/2)",
        Expert(dataclasses.replace(ours, axle=2 * ours.axle)),
        axle=ours.axle,
    )
    run(
        "per-wheel clip instead of scaling",
        Expert(ours),
        motor=_per_wheel_clip(ours.max_wheel_speed),
    )
    run("beta = 0.4 taken in metres", Expert(dataclasses.replace(ours, beta=0.4)))
    run("no reverse gear", Expert(dataclasses.replace(ours, reverse_gear=False)))
    return out


def _main() -> None:
    p = argparse.ArgumentParser(description=reference_statistics.__doc__)
    p.add_argument("-n", type=int, default=4000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--hysteresis", type=float, default=None)
    p.add_argument("--sweep", action="store_true", help="run hysteresis_sweep() instead")
    a = p.parse_args()
    if a.sweep:
        hysteresis_sweep()
    else:
        reference_statistics(a.n, a.seed, a.steps, a.hysteresis)


if __name__ == "__main__":
    _main()
