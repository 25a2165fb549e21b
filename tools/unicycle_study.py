"""The expert's reference statistics on the exact unicycle, quoted in docs/EXPERT.md:

python tools/unicycle_study.py                  # the variants table (reference_statistics(4000, 0))
python tools/unicycle_study.py --sweep          # the hysteresis table (hysteresis_sweep())
python tools/unicycle_study.py --hysteresis 0.02 -n 4000 --seed 0
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert, unicycle_command, wheel_speeds
from marxbot_mj.expert.unicycle import (
    TASK1_GOAL,
    sample_disc_poses,
    sample_task1_initial_poses,
    simulate,
)
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_distance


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
