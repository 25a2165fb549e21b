"""Plans round the station for the 'smooth' expert, checked by rolling the law out.

The expert's own law is the path: each candidate leg (Park-Kuipers towards a target pose, in
forward or reverse gear) is rolled out on the exact unicycle (`marxbot_mj.expert.unicycle.arc_step`)
and kept only if the robot disc stays `margin` clear of the station boxes (or, from a start
closer than that, never comes closer than it starts). Candidates from a pose:

* the goal directly, in either gear (and, where given, the base law: Task 1's 'clearance');
* a first waypoint W_i, in either gear, then the cheapest way on from W_i: the goal directly
  or further waypoints (the waypoint-to-waypoint costs are goal-free, rolled out once and
  closed by Floyd-Warshall).

Cost = control steps of the roll-outs. The expert steers to the first target only and plans
again from the pose where it hands over (within `handover` of a waypoint), so the plan absorbs
the physics' small departures from the unicycle; with `replan_every` it also plans again every
so many steps (every step: its command depends on the present pose alone). Waypoints: a ring
round the station centre, at each bearing four headings (tangent either way, radially in and
out). Figures and tuning: docs/EXPERT.md, Part 3.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert, unicycle_command, wheel_speeds
from marxbot_mj.expert.unicycle import arc_step
from marxbot_mj.fields import validate
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_distance

__all__ = [
    "PlannerConfig",
    "waypoints",
    "rollout",
    "rollout_base",
    "plan",
    "onward_costs",
    "clearance_needed",
    "GOAL",
    "BASE",
    "WAYPOINT",
]

GOAL, BASE, WAYPOINT = 0, 1, 2  # kinds of leg: Park-Kuipers to the goal, the base law, a waypoint


@dataclass(frozen=True)
class PlannerConfig:
    ring_radius: float = 0.55  # m, waypoints round the station centre (the origin)
    bearings: int = 12  # waypoint bearings, evenly spaced
    handover: float = 0.15  # m: a waypoint is passed within this (Park-Kuipers slows below it)
    margin: float = 0.025  # m of clearance the robot disc keeps from the station in roll-outs
    max_steps: int = 260  # control steps a roll-out may take
    arrive: float = 0.05  # m: a goal leg ends here (the near-goal law takes over)
    prefer_base: bool = False  # take the base law whenever it is clear (Task 1)
    forward_only: bool = False  # no reverse-gear legs (to measure what reversing gains)
    # Plan afresh from the present pose at least every this many control steps (0: only where
    # a leg ends or the robot drifts): 1 makes the command a function of the present state.
    replan_every: int = 0

    def __post_init__(self) -> None:
        positive, count = {"above": 0}, {"low": 1}
        validate(self, owner="PlannerConfig.", rules={
            **dict.fromkeys(("ring_radius", "handover", "margin", "arrive"), positive),
            **dict.fromkeys(("bearings", "max_steps"), count),
            "replan_every": {"low": 0},
        })  # fmt: skip


def waypoints(config: PlannerConfig) -> np.ndarray:
    """(4 * bearings, 3) waypoint poses: per bearing, tangent CCW, tangent CW, in, out."""
    b = np.arange(config.bearings) * 2 * np.pi / config.bearings
    headings = np.stack([b + np.pi / 2, b - np.pi / 2, b + np.pi, b], axis=1)  # (B, 4)
    r = config.ring_radius
    xy = np.repeat(np.stack([r * np.cos(b), r * np.sin(b)], axis=1), 4, axis=0)
    yaw = np.angle(np.exp(1j * headings.ravel()))
    return np.column_stack([xy, yaw])


def clearance_needed(start_clearance: np.ndarray, margin: float) -> np.ndarray:
    """(K,) distance a roll-out must keep from the boxes: radius + margin, or just under its
    start's distance `start_clearance` (K,) where that is closer (it must not close in)."""
    return np.minimum(C.ROBOT_RADIUS + margin, start_clearance - 0.002)


def rollout(
    start: np.ndarray,
    target: np.ndarray,
    reverse: np.ndarray,
    stop: np.ndarray,
    law: ExpertConfig,
    config: PlannerConfig,
) -> np.ndarray:
    """(K,) control steps for Park-Kuipers to bring each start within `stop` (K,) m of its
    target (K, 3) in its gear (K,) bool, on the unicycle; -1 where it comes too close to the
    station or takes more than max_steps."""
    pose = np.array(start, dtype=float)
    need = clearance_needed(station_distance(pose[:, :2]), config.margin)
    steps = np.full(len(pose), -1)
    live = np.arange(len(pose))
    target, reverse = np.asarray(target, float), np.asarray(reverse, bool)
    for t in range(config.max_steps + 1):
        r = np.hypot(*(pose[:, :2] - target[live, :2]).T)
        hit = station_distance(pose[:, :2]) < need[live]
        done = (r < stop[live]) & ~hit
        steps[live[done]] = t
        keep = ~(done | hit)
        live, pose = live[keep], pose[keep]
        if len(live) == 0 or t == config.max_steps:
            break
        v, omega = unicycle_command(pose, target[live], law, reverse[live])
        pose = arc_step(pose, wheel_speeds(v, omega, law)[1], law.axle, C.CONTROL_TIMESTEP)
    return steps


def rollout_base(
    start: np.ndarray, goal: np.ndarray, law: ExpertConfig, config: PlannerConfig
) -> np.ndarray:
    """(K,) control steps for the base law (its own gear and detour rules, from fresh flags) to
    bring each start within `arrive` of its goal, as `rollout`."""
    expert = Expert(law)
    expert.reset(len(start))
    pose = np.array(start, dtype=float)
    need = clearance_needed(station_distance(pose[:, :2]), config.margin)
    steps = np.full(len(pose), -1)
    live = np.ones(len(pose), bool)
    for t in range(config.max_steps + 1):
        r = np.hypot(*(pose[:, :2] - goal[:, :2]).T)
        live &= station_distance(pose[:, :2]) >= need
        done = live & (r < config.arrive)
        steps[done] = t
        live &= ~done
        if not live.any() or t == config.max_steps:
            break
        _, wheels = expert(pose, goal, live)
        pose = np.where(live[:, None], arc_step(pose, wheels, law.axle, C.CONTROL_TIMESTEP), pose)
    return steps


@functools.lru_cache(maxsize=4)
def waypoint_costs(law: ExpertConfig, config: PlannerConfig) -> np.ndarray:
    """(M, M) cheapest steps from waypoint i to waypoint j over any chain of waypoints (inf
    where none is clear); goal-free, so rolled out once per (law, config)."""
    w = waypoints(config)
    m = len(w)
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    i, j = np.tile(i.ravel(), 2), np.tile(j.ravel(), 2)
    rev = np.repeat([False, True], m * m)
    steps = rollout(w[i], w[j], rev, np.full(len(i), config.handover), law, config)
    cost = _steps(steps).reshape(2, m, m)[: 1 if config.forward_only else 2].min(axis=0)
    cost = cost + _skipped(law, config)
    np.fill_diagonal(cost, 0.0)
    for k in range(m):  # Floyd-Warshall
        cost = np.minimum(cost, cost[:, k : k + 1] + cost[k : k + 1, :])
    return cost


def plan(
    robot: np.ndarray,
    goal: np.ndarray,
    law: ExpertConfig,
    config: PlannerConfig,
    base: ExpertConfig | None = None,
    onward: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first leg of the cheapest clear plan from each robot pose (K, 3) to its goal (K, 3).

    `law` gives Park-Kuipers' gains; `base` (or None) adds the base law as a direct candidate,
    taken wherever it is clear if config.prefer_base (then nothing else is rolled out there).
    `onward` (K, M): `onward_costs(goal, ...)`, where the caller keeps them (they depend on the
    goal alone); None: computed here.

    Returns kind (K,) int (GOAL, BASE or WAYPOINT), target (K, 3), reverse (K,) bool and the
    plan's cost in steps (K,) float, inf where nothing is clear (then: the base law if given,
    else the goal in forward gear).
    """
    k = len(robot)
    kind, target = np.full(k, GOAL), np.array(goal, dtype=float)
    reverse, cost = np.zeros(k, bool), np.full(k, np.inf)
    base_cost = np.full(k, np.inf)
    if base is not None:
        base_cost = _steps(rollout_base(robot, goal, base, config))
    rest = ~np.isfinite(base_cost) if config.prefer_base else np.ones(k, bool)
    if rest.any():
        cached = None if onward is None else onward[rest]
        kind[rest], target[rest], reverse[rest], cost[rest] = _plan_legs(
            robot[rest], goal[rest], law, config, cached
        )
    # The base law where it is clear and no worse, and where nothing at all is clear.
    take = (np.isfinite(base_cost) & (base_cost <= cost)) | (
        ~np.isfinite(cost) & (base is not None)
    )
    kind, cost = np.where(take, BASE, kind), np.where(take, base_cost, cost)
    return kind, np.where(take[:, None], goal, target), reverse & ~take, cost


def onward_costs(goal: np.ndarray, law: ExpertConfig, config: PlannerConfig) -> np.ndarray:
    """(K, M) cheapest steps from each waypoint on to each goal (K, 3), over any chain of
    waypoints and a last leg in either gear."""
    k, w = len(goal), waypoints(config)
    m = len(w)
    rows, cols = np.repeat(np.arange(k), m), np.tile(np.arange(m), k)
    last = _legs(w[cols], goal[rows], config.arrive, law, config).reshape(k, m, 2).min(axis=2)
    return (waypoint_costs(law, config)[None, :, :] + last[:, None, :]).min(axis=2)


def _plan_legs(
    robot: np.ndarray,
    goal: np.ndarray,
    law: ExpertConfig,
    config: PlannerConfig,
    onward: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`plan` over Park-Kuipers legs only: the goal directly or via waypoints."""
    k, w = len(robot), waypoints(config)
    m = len(w)
    direct = _legs(robot, goal, config.arrive, law, config)  # (K, 2): forward, reverse
    rows, cols = np.repeat(np.arange(k), m), np.tile(np.arange(m), k)
    first = _legs(robot[rows], w[cols], config.handover, law, config).reshape(k, m, 2)
    # A waypoint already within reach is where the robot is: go on to the next one instead.
    reached = np.hypot(*(robot[rows, :2] - w[cols, :2]).T).reshape(k, m) < 1.5 * config.handover
    first[reached] = np.inf
    if onward is None:
        onward = onward_costs(goal, law, config)
    via = (first + _skipped(law, config) + onward[:, :, None]).reshape(k, 2 * m)
    best_via, best_direct = via.argmin(axis=1), direct.argmin(axis=1)
    via_cost = via[np.arange(k), best_via]
    direct_cost = direct[np.arange(k), best_direct]
    use_via = via_cost < direct_cost
    kind = np.where(use_via, WAYPOINT, GOAL)
    target = np.where(use_via[:, None], w[best_via // 2], goal)
    reverse = np.where(use_via, best_via % 2 == 1, best_direct == 1)
    cost = np.minimum(via_cost, direct_cost)
    return kind, target, reverse & np.isfinite(cost), cost


def _legs(
    start: np.ndarray, target: np.ndarray, stop: float, law: ExpertConfig, config: PlannerConfig
) -> np.ndarray:
    """(K, 2) costs of Park-Kuipers legs start -> target (K, 3) each, forward and reverse."""
    k = len(start)
    steps = rollout(
        np.repeat(start, 2, axis=0),
        np.repeat(target, 2, axis=0),
        np.tile([False, True], k),
        np.full(2 * k, stop),
        law,
        config,
    )
    cost = _steps(steps).reshape(k, 2)
    if config.forward_only:
        cost[:, 1] = np.inf
    return cost


def _skipped(law: ExpertConfig, config: PlannerConfig) -> float:
    """Steps to add per waypoint: legs from a waypoint are rolled out from the waypoint itself,
    but the robot hands over `handover` short of it."""
    return config.handover / (law.v_max * C.CONTROL_TIMESTEP)


def _steps(steps: np.ndarray) -> np.ndarray:
    """Roll-out steps as float costs, inf where the leg is not clear."""
    return np.where(steps >= 0, steps, np.inf).astype(float)
