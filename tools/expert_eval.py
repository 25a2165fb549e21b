"""The experts' figures in docs/EXPERT.md: physics runs, off-path starts, the blank-scan search.

    python tools/expert_eval.py physics --task fixed_goal --expert smooth --seed 0
    python tools/expert_eval.py physics --task fixed_goal --variant no-near --search
    python tools/expert_eval.py offpath --kind disc     # or strip
    python tools/expert_eval.py labels                  # the near-goal label grid

`drive` runs an expert in MuJoCo by the episode's rules (the runner's `Rollout`: the same model,
control step, contact sensor, scans and `sees_station` as `marxbot-mj generate`), without
writing a dataset.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

import numpy as np

from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import EXPERTS, expert_config
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.expert.search import SearchConfig
from marxbot_mj.expert.smooth import NEAR, SEARCH, TURN, SmoothExpertConfig
from marxbot_mj.expert.unicycle import TASK1_GOAL
from marxbot_mj.world import constants as C
from marxbot_mj.world import stations
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import station_distance

__all__ = ["drive", "summarize", "variant_config", "offpath_starts", "label_grid", "grid_metrics"]

VARIANTS = (
    "smooth",
    "no-near",
    "no-backoff",
    "no-corridor",
    "no-planner",
    "forward-only",
    "with-search",
)


def variant_config(task: str, variant: str = "smooth", expert: str = "smooth") -> ExpertConfig:
    """The named expert, or the 'smooth' one with one part removed (for with/without tables)."""
    if variant == "smooth":
        return expert_config(expert, task)
    cfg = expert_config("smooth", task)
    assert isinstance(cfg, SmoothExpertConfig) and cfg.near is not None and cfg.planner
    if variant == "no-near":
        return dataclasses.replace(cfg, near=None)
    if variant == "no-backoff":  # a stall is never detected
        return dataclasses.replace(cfg, near=dataclasses.replace(cfg.near, stall_lateral=1e9))
    if variant == "with-search":  # Task 2 has none by default
        return dataclasses.replace(cfg, search=SearchConfig())
    if variant == "no-corridor":
        return dataclasses.replace(cfg, near=dataclasses.replace(cfg.near, corridor=0.0))
    if variant == "no-planner":
        return dataclasses.replace(cfg, planner=None)
    if variant == "forward-only":  # the planner's legs never reverse
        return dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, forward_only=True))
    raise ValueError(f"unknown variant {variant!r}: choose one of {', '.join(VARIANTS)}")


def drive(
    expert: Expert,
    initial: np.ndarray,
    goals: np.ndarray,
    *,
    station: str = "mono",
    max_steps: int = C.EPISODE_STEPS,
    scan: bool = True,
    threads: int = 0,
    noise: float = 0.0,
    bias: float = 0.0,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Run `expert`'s parameters from `initial` (N, 3) to `goals` (N, 3) in physics, by the
    episode's rules (a `Rollout`, as `marxbot-mj generate` plays it), without a dataset.

    The expert sees `sees_station` from the scan as in the runner; `scan` False hands it a
    station always in sight instead (for the tables without the search). `noise` > 0 drives
    with the expert's command plus Gaussian noise of that std (m/s, per wheel, seeded), and
    `bias` a steady turn per run (-bias, +bias on the wheels, random sign): a stand-in for a
    learned controller, labelled by the expert where it goes.
    Returns per run: reached, steps (first step within tolerance, -1 never), contact (touched
    the station), pinned (touching it at the end without having reached), final pose, and per
    run and step (N, T): pose (N, T, 3), command (N, T, 2), mode (-1 for a plain Expert),
    sees, live (the run was still going).
    """
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.runner.mujoco_backend import MujocoBatchBackend
    from marxbot_mj.runner.rollout import Rollout
    from marxbot_mj.world.scene import build_model, build_static_model

    n = len(initial)
    goals = np.ascontiguousarray(np.broadcast_to(np.asarray(goals, dtype=float), (n, 3)))
    backend = MujocoBatchBackend(
        build_model(station, rangefinders=False), build_static_model(station), n, threads
    )
    episode = EpisodeConfig(station=station, max_steps=max_steps)
    config = expert.config
    if not scan and getattr(config, "search", None) is not None:  # the station always in sight
        config = dataclasses.replace(config, search=None)
    rollout = Rollout(backend, episode, expert=config)
    rows = np.arange(n)
    rollout.start(rows, np.asarray(initial, dtype=float), goals, rows, seed)
    contact, touching = np.zeros(n, bool), np.zeros(n, bool)
    rec: dict[str, list[np.ndarray]] = {k: [] for k in ("pose", "command", "mode", "sees", "live")}
    rng = np.random.default_rng(seed)
    offset = bias * np.outer(rng.choice([-1.0, 1.0], n), [-1.0, 1.0])
    live = rollout.active.copy()
    while live.any():
        obs = rollout.observe()
        command = obs.expert_command
        mode = rollout.expert.mode if hasattr(rollout.expert, "mode") else np.full(n, -1)
        sees = np.any(obs.scan_colour != 128, axis=(1, 2)) if scan else np.ones(n, bool)
        for key, value in zip(rec, (obs.robot_pose, command, mode, sees, live), strict=True):
            rec[key].append(np.array(value))
        applied = command + offset + noise * rng.standard_normal(command.shape)
        done, _ = rollout.act(applied)
        touching = np.where(live, rollout.contact, touching)
        contact |= touching & live
        rollout.run_of[done] = -1
        live = rollout.active.copy()
    out = {key: np.stack(value, axis=1) for key, value in rec.items()}
    first = rollout.first_reached.copy()
    reached = first >= 0
    out.update(reached=reached, steps=first, contact=contact, pinned=~reached & touching)
    out.update(final=backend.poses(n), initial=np.asarray(initial, dtype=float), goals=goals)
    return out


def summarize(res: dict[str, np.ndarray]) -> dict[str, Any]:
    """Success, contact and step figures of a `drive` result; search figures if scanned."""
    k = res["steps"][res["reached"]]
    row: dict[str, Any] = {
        "runs": len(res["reached"]),
        "reached": float(res["reached"].mean()),
        "contact": float(res["contact"].mean()),
        "pinned": int(res["pinned"].sum()),
        "steps": {q: float(np.percentile(k, p)) for q, p in (("p50", 50), ("p90", 90), ("p99", 99))}
        | {"max": int(k.max()) if len(k) else -1},
    }
    blank = ~res["sees"] & res["live"]
    if blank.any():
        start_blank = blank[:, 0]
        sight = np.argmax(res["sees"], axis=1)
        row["blank_at_start"] = float(start_blank.mean())
        row["sight_steps"] = {
            "mean": float(sight[start_blank].mean()),
            "p50": float(np.median(sight[start_blank])),
            "p90": float(np.percentile(sight[start_blank], 90)),
            "max": int(sight[start_blank].max()),
            "never": int((~res["sees"].any(axis=1))[start_blank].sum()),
        }
        row["blank_steps"] = int(blank.sum())
        row["blank_labelled_search"] = float((res["mode"][blank] == SEARCH).mean())
        row["blank_labelled_turn"] = float((res["mode"][blank] == TURN).mean())
    return row


def offpath_starts(kind: str, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) Task 1 starts off the expert's paths, clear of the station by 1 mm.

    'disc': within 10 cm of the goal, any heading. 'strip': just past the goal in the strip
    between it and the station (x in [0, 0.3898] m, |y| <= 0.085 m; in the cavity the arms
    leave |y| <= 1.5 cm), heading within 45 deg of the goal's.
    """
    rng = np.random.default_rng(seed)
    out = np.empty((0, 3))
    while len(out) < n:
        m = 4 * n
        if kind == "disc":
            r, b = 0.1 * np.sqrt(rng.uniform(size=m)), rng.uniform(-np.pi, np.pi, m)
            xy = TASK1_GOAL[:2] + np.column_stack([r * np.cos(b), r * np.sin(b)])
            yaw = rng.uniform(-np.pi, np.pi, m)
        elif kind == "strip":
            xy = np.column_stack(
                [rng.uniform(0.0, TASK1_GOAL[0], m), rng.uniform(-0.085, 0.085, m)]
            )
            yaw = TASK1_GOAL[2] + rng.uniform(-np.pi / 4, np.pi / 4, m)
        else:
            raise ValueError(f"unknown kind {kind!r}: choose disc or strip")
        keep = station_distance(xy) >= C.ROBOT_RADIUS + 0.001
        out = np.concatenate([out, np.column_stack([xy, wrap_angle(yaw, include_pi=True)])[keep]])
    return out[:n]


def label_grid(
    half_x: float = 0.05,
    half_y: float = 0.05,
    step: float = 0.0025,
    degrees: float = 10.0,
    degree_step: float = 1.0,
) -> tuple[np.ndarray, tuple[int, int, int]]:
    """World poses (M, 3) on a goal-frame grid round the Task 1 goal (x past the goal, y left,
    heading error), and the grid's shape (x, y, heading); y steps are step / 5 where y spans
    less than a fifth of x."""
    xs = np.linspace(-half_x, half_x, int(round(2 * half_x / step)) + 1)
    y_step = step / 5 if half_y < half_x / 5 else step
    ys = np.linspace(-half_y, half_y, int(round(2 * half_y / y_step)) + 1)
    hs = np.radians(np.linspace(-degrees, degrees, int(round(2 * degrees / degree_step)) + 1))
    x, y, h = np.meshgrid(xs, ys, hs, indexing="ij")
    g = TASK1_GOAL
    c, s = math.cos(g[2]), math.sin(g[2])
    world = np.column_stack(
        [
            g[0] + c * x.ravel() - s * y.ravel(),
            g[1] + s * x.ravel() + c * y.ravel(),
            g[2] + h.ravel(),
        ]
    )
    world[:, 2] = wrap_angle(world[:, 2], include_pi=True)
    return world, x.shape


def grid_metrics(
    expert: Expert, poses: np.ndarray, shape: tuple[int, ...], *, entered: bool = False
) -> dict[str, float]:
    """The labels an expert gives on the grid, each pose the first step of its run (`entered`:
    a 'smooth' run already in its NEAR mode, as after coming within radius_in): max and median
    |omega|, max |v|, the largest omega jump between neighbouring cells, the share of
    neighbouring pairs whose omega jumps by more than 0.5 rad/s, and of those whose omega flips
    sign with both above 0.5 rad/s (a flip, not a smooth zero crossing)."""
    expert.reset(len(poses))
    if entered:
        expert._mode[:] = NEAR
    _, wheels = expert(poses, TASK1_GOAL)
    v = wheels.mean(axis=1).reshape(shape)
    omega = ((wheels[:, 1] - wheels[:, 0]) / C.AXLE).reshape(shape)
    jump, big, flips, pairs = 0.0, 0, 0, 0
    for axis in range(omega.ndim):
        a, b = np.moveaxis(omega, axis, 0)[1:], np.moveaxis(omega, axis, 0)[:-1]
        jump = max(jump, float(np.abs(a - b).max()))
        big += int((np.abs(a - b) > 0.5).sum())
        flips += int(((np.sign(a) != np.sign(b)) & (np.abs(a) > 0.5) & (np.abs(b) > 0.5)).sum())
        pairs += a.size
    return {
        "max|omega|": float(np.abs(omega).max()),
        "median|omega|": float(np.median(np.abs(omega))),
        "max|v|": float(np.abs(v).max()),
        "max jump omega": jump,
        "jumps > 0.5 %": 100.0 * big / pairs,
        "flips %": 100.0 * flips / pairs,
    }


def _physics(args: argparse.Namespace) -> None:
    initial, goals = draw_runs(args.task, "uniform", args.seed, args.runs)
    cfg = variant_config(args.task, args.variant, args.expert)
    res = drive(
        Expert(cfg), initial, goals, station=args.station, scan=args.search, max_steps=args.steps
    )
    name = f"{args.expert if args.variant == 'smooth' else args.variant}"
    print(f"{name} {args.task} {args.station} seed {args.seed}:", summarize(res))


def _offpath(args: argparse.Namespace) -> None:
    starts = offpath_starts(args.kind, args.runs, args.seed)
    for name in ("clearance", "smooth") if args.variant == "smooth" else (args.variant,):
        cfg = expert_config(name, "fixed_goal") if name == "clearance" else None
        res = drive(Expert(cfg or variant_config("fixed_goal", name)), starts, TASK1_GOAL)
        print(
            f"{name} off-path {args.kind} ({args.runs} starts, seed {args.seed}):", summarize(res)
        )


LABEL_BOXES = {  # goal-frame half-widths x, y (m), grid step in x (m), heading (deg)
    "x, y +-5 cm, heading +-10 deg": (0.05, 0.05, 0.0025, 10.0),
    "x +-2 cm, y +-5 mm, heading +-10 deg": (0.02, 0.005, 0.001, 10.0),
    "x +-2 cm, y +-1 mm, heading +-3 deg": (0.02, 0.001, 0.001, 3.0),
}


def _labels(args: argparse.Namespace) -> None:
    for label, (half_x, half_y, step, degrees) in LABEL_BOXES.items():
        poses, shape = label_grid(half_x, half_y, step, degrees, degrees / 10)
        print(f"{label}: {len(poses)} poses")
        for name, entered in (("clearance", False), ("smooth", False), ("smooth", True)):
            m = grid_metrics(
                Expert(expert_config(name, "fixed_goal")), poses, shape, entered=entered
            )
            tag = f"{name}{' (entered)' if entered else ''}"
            print(f"  {tag:<18}", "  ".join(f"{k} {v:.3f}" for k, v in m.items()))


def _learner(args: argparse.Namespace) -> None:
    """The expert's command plus wheel noise drives; what does the expert label near the goal?"""
    initial, goals = draw_runs("fixed_goal", "uniform", args.seed, args.runs)
    for name in ("clearance", "smooth"):
        expert = Expert(expert_config(name, "fixed_goal"))
        res = drive(expert, initial, goals, noise=args.noise, bias=args.bias)
        near = res["live"] & (
            np.hypot(*(res["pose"][..., :2] - TASK1_GOAL[:2]).transpose(2, 0, 1)) < 0.02
        )
        omega = (res["command"][..., 1] - res["command"][..., 0]) / C.AXLE
        v = res["command"].mean(axis=-1)
        print(
            f"{name} + noise {args.noise}, bias {args.bias} m/s:",
            summarize(res),
            f"states within 2 cm: {near.sum() / res['live'].sum():.3f}, their labels: "
            f"median |omega| {np.median(np.abs(omega[near])):.3f} rad/s, "
            f"|omega| > 1 rad/s {np.mean(np.abs(omega[near]) > 1):.3f}, "
            f"median |v| {1000 * np.median(np.abs(v[near])):.2f} mm/s",
        )


def _search(args: argparse.Namespace) -> None:
    """Unicycle sweep of the search arc (sight = within SCAN_RANGE of a box, as the scan)."""
    from marxbot_mj.expert.unicycle import arc_step, goal_reached

    initial, goals = draw_runs("fixed_goal", "uniform", args.seed, args.runs)
    blank = station_distance(initial[:, :2]) > C.SCAN_RANGE
    print(f"{blank.mean():.4f} of {args.runs} Task 1 starts see nothing (seed {args.seed})")
    b = initial[blank]
    for radius in (0.3, 0.5, 0.75, 1.0, 1.5, 3.0, math.inf):  # fastest arcs: outer wheel 0.3 m/s
        v = C.MAX_WHEEL_SPEED / (1 + C.AXLE / 2 / radius)
        wheels = np.tile([v - v / radius * C.AXLE / 2, v + v / radius * C.AXLE / 2], (len(b), 1))
        pose, sight = b.copy(), np.full(len(b), -1)
        for t in range(C.EPISODE_STEPS):
            sight[(sight < 0) & (station_distance(pose[:, :2]) < C.SCAN_RANGE)] = t
            pose = arc_step(pose, wheels, C.AXLE, C.CONTROL_TIMESTEP)
        seen = sight >= 0
        print(
            f"arc alone, radius {radius:4} m: brings {seen.mean():.3f} of them into sight in"
            f" 200 steps, {(seen & (sight <= 30)).mean():.3f} in 30;"
            f" median {np.median(sight[seen]):.0f}"
        )
    base = expert_config("smooth", "fixed_goal")
    for radius in (0.5, 1.0, 1.5):
        for horizon in (25, 40, 60):
            v = C.MAX_WHEEL_SPEED / (1 + C.AXLE / 2 / radius)
            search = SearchConfig(v=v, omega=v / radius, horizon=horizon)
            expert = Expert(dataclasses.replace(base, search=search))
            expert.reset(len(initial))
            pose, reached = initial.copy(), np.full(len(initial), -1)
            sight, labels = np.full(len(initial), -1), []
            for t in range(C.EPISODE_STEPS):
                sees = station_distance(pose[:, :2]) < C.SCAN_RANGE
                sight[(sight < 0) & sees] = t
                _, wheels = expert(pose, goals, sees_station=sees)
                labels.append(expert.mode[~sees & (reached < 0)])
                pose = arc_step(pose, wheels, C.AXLE, C.CONTROL_TIMESTEP)
                reached[(reached < 0) & goal_reached(pose, goals)] = t + 1
            labels = np.concatenate(labels)
            print(
                f"expert, radius {radius} m, horizon {horizon}: reached {(reached >= 0).mean():.4f}"
                f" (max {reached.max()} steps); blank starts in sight after mean"
                f" {sight[blank].mean():.1f}, max {sight[blank].max()} steps; blank steps"
                f" labelled search {(labels == SEARCH).mean():.3f},"
                f" turn {(labels == TURN).mean():.3f}"
            )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(required=True)
    q = sub.add_parser("physics", help="success, contact and steps of 2000 runs")
    q.add_argument("--task", default="fixed_goal", choices=tasks.names())
    q.add_argument("--expert", default="smooth", choices=EXPERTS)
    q.add_argument("--variant", default="smooth", choices=VARIANTS)
    q.add_argument("--station", default="mono", choices=stations.names())
    q.add_argument("--search", action="store_true", help="scan and pass sees_station")
    q.add_argument("--steps", type=int, default=C.EPISODE_STEPS)
    q.set_defaults(func=_physics)
    q = sub.add_parser("offpath", help="Task 1 starts off the expert's paths")
    q.add_argument("--kind", default="disc", choices=["disc", "strip"])
    q.add_argument("--variant", default="smooth", choices=VARIANTS, help="default: both experts")
    q.set_defaults(func=_offpath, runs=1000)
    q = sub.add_parser("labels", help="the labels on a grid round the Task 1 goal")
    q.set_defaults(func=_labels)
    q = sub.add_parser("search", help="unicycle sweep of the blank-scan search arc, Task 1")
    q.set_defaults(func=_search)
    q = sub.add_parser("learner", help="a noisy stand-in for a learned controller, Task 1")
    q.add_argument("--noise", type=float, default=0.006, help="m/s per wheel (std)")
    q.add_argument("--bias", type=float, default=0.0, help="m/s, a steady turn per run")
    q.set_defaults(func=_learner)
    for q in sub.choices.values():
        q.add_argument("--seed", type=int, default=0)
        if q.prog.split()[-1] != "labels":
            q.add_argument("--runs", type=int, default=q.get_default("runs") or 2000)
    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
