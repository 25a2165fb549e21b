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

The roll-outs step all the candidates of all the runs that plan at a control step together
(numpy over runs and candidates, `_step`, bit for bit the law's and the unicycle's arithmetic),
the cheapest lower bound first, and drop a candidate once its bound shows it cannot win
(`_search`): the plans are exactly those of rolling every candidate out to its end.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.expert.legs import (
    _FIRST,
    _FLIP,
    _SIGN,
    _STOP,
    _THEN,
    _TX,
    _TY,
    _TYAW,
    _check,
    _guarded,
    _leg_table,
    _step,
    _touches,
)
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
    if not np.isfinite(pose).all():
        raise ValueError("robot_pose and goal_pose must be finite")
    need = clearance_needed(station_distance(pose[:, :2]), config.margin)
    legs = _leg_table(target, reverse, stop, need)
    guard = _guarded(legs)
    steps = np.full(len(pose), -1)
    live = np.arange(len(pose))
    pose = np.ascontiguousarray(pose.T)  # rows x, y, yaw
    with np.errstate(over="ignore"):  # the law's |kappa|^lam may overflow: v -> 0, finite
        for t in range(config.max_steps + 1):
            hit, done, _ = _check(legs, pose)
            steps[live[done]] = t
            keep = np.flatnonzero(~(done | hit))
            if len(keep) < len(live):
                live, legs, pose = live[keep], legs[:, keep], pose[:, keep]
            if len(live) == 0 or t == config.max_steps:
                break
            pose = _step(legs, pose, law, guard)
    return steps


def rollout_base(
    start: np.ndarray, goal: np.ndarray, law: ExpertConfig, config: PlannerConfig
) -> np.ndarray:
    """(K,) control steps for the base law (its own gear and detour rules, from fresh flags) to
    bring each start within `arrive` of its goal, as `rollout`."""
    expert = Expert(law)  # its gear and detour rules; the law and the step as `_step`'s
    expert.reset(len(start))
    pose = np.array(start, dtype=float)
    goal = np.array(np.broadcast_to(goal, pose.shape), dtype=float)
    if not (np.isfinite(pose).all() and np.isfinite(goal).all()):
        raise ValueError("robot_pose and goal_pose must be finite")
    need = clearance_needed(station_distance(pose[:, :2]), config.margin)
    steps = np.full(len(pose), -1)
    live = np.arange(len(pose))  # the runs still going, whose rows pose and the expert hold
    legs = np.empty((_SIGN + 1, len(pose)))
    with np.errstate(over="ignore"):  # the law's |kappa|^lam may overflow: v -> 0, finite
        for t in range(config.max_steps + 1):
            r = np.hypot(*(pose[:, :2] - goal[:, :2]).T)
            clear = ~_touches(pose[:, 0], pose[:, 1], need)
            done = clear & (r < config.arrive)
            steps[live[done]] = t
            keep = np.flatnonzero(clear & ~done)
            if len(keep) < len(live):
                live, pose, goal, need = live[keep], pose[keep], goal[keep], need[keep]
                legs = legs[:, : len(keep)]
                expert.keep_rows(keep)
            if len(live) == 0 or t == config.max_steps:
                break
            target, gear = expert._targets(pose, goal)  # as Expert.__call__, every run active
            legs[_TX], legs[_TY] = target[:, 0], target[:, 1]
            legs[_FLIP] = np.where(gear, np.pi, 0.0)
            legs[_TYAW] = target[:, 2] + legs[_FLIP]
            legs[_SIGN] = np.where(gear, -1.0, 1.0)
            pose = _step(legs, pose.T, law, None).T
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
    onward: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first leg of the cheapest clear plan from each robot pose (K, 3) to its goal (K, 3).

    `law` gives Park-Kuipers' gains; `base` (or None) adds the base law as a direct candidate,
    taken wherever it is clear if config.prefer_base (then nothing else is rolled out there).
    `onward` (K, M): `onward_costs(goal, ...)`, where the caller keeps them (they depend on the
    goal alone), or a function giving those of the rows a (K,) bool mask selects (called only
    where legs are planned); None: computed here.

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
        cached = onward(rest) if callable(onward) else None if onward is None else onward[rest]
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
    """`plan` over Park-Kuipers legs only: the goal directly or via waypoints.

    The candidates of a run, by rank: the goal in forward then reverse gear, then waypoint j in
    forward then reverse gear (j = 0 .. M - 1); the plan is the cheapest, the first by rank where
    costs tie. See `_search` for how it is found without rolling every candidate out."""
    k, w = len(robot), waypoints(config)
    m = len(w)
    if onward is None:
        onward = onward_costs(goal, law, config)
    per = 2 + 2 * m  # candidates per run
    rows, cols = np.repeat(np.arange(k), m), np.tile(np.arange(m), k)
    # A waypoint already within reach is where the robot is: go on to the next one instead.
    reached = np.hypot(*(robot[rows, :2] - w[cols, :2]).T).reshape(k, m) < 1.5 * config.handover
    # A candidate costs (steps + first) + then: steps, or `steps + _skipped + onward` (summed in
    # that order) for a waypoint; inf where it is not clear.
    first = np.zeros((k, per))
    first[:, 2:] = _skipped(law, config)
    then = np.zeros((k, per))
    then[:, 2:] = np.repeat(np.where(reached, np.inf, onward), 2, axis=1)
    if config.forward_only:
        then[:, 1::2] = np.inf
    target = np.empty((k, per, 3))
    target[:, :2] = goal[:, None]
    target[:, 2:] = np.repeat(w, 2, axis=0)
    stop = np.full(per, config.handover)
    stop[:2] = config.arrive
    need = clearance_needed(station_distance(robot[:, :2]), config.margin)
    legs = _leg_table(
        target.reshape(-1, 3),
        np.tile(np.arange(per) % 2 == 1, k),
        np.tile(stop, k),
        np.repeat(need, per),
        first.ravel(),
        then.ravel(),
    )
    best, best_rank = _search(legs, robot, per, law, config)
    found = np.isfinite(best)
    via = found & (best_rank >= 2)
    kind = np.where(via, WAYPOINT, GOAL)
    target = np.where(via[:, None], w[np.where(via, (best_rank - 2) // 2, 0)], goal)
    reverse = found & np.where(via, (best_rank - 2) % 2 == 1, best_rank == 1)
    return kind, target, reverse, best


# Candidates whose bound is within this many steps of their run's lowest are stepped together:
# fewer passes, each of a few more legs (a pass costs as much as stepping some hundreds of legs).
_SLACK = 3.0


def _search(
    legs: np.ndarray, robot: np.ndarray, per: int, law: ExpertConfig, config: PlannerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Each run's cheapest candidate: (cost (K,), rank (K,)), the lowest rank among equal costs;
    cost inf where none is clear. Candidate c is leg c of `legs`, of run c // per and rank
    c % per, from its run's robot pose (K, 3).

    All runs' candidates are rolled out together, those with the lowest lower bound on their
    cost first (the steps so far, plus the steps that the straight distance left needs at full
    speed; then `_FIRST` and `_THEN` added), and a candidate is dropped as soon as its bound
    shows that it cannot cost less than its run's best so far (or as little, ranked before it):
    the costs of the candidates that win are those of rolling every candidate out."""
    k = len(robot)
    # A unicycle step moves at most max_wheel_speed * dt, so a leg still r from its target ends
    # after more than (r - stop) / that further steps (the margin: rounding).
    per_step = (1.0 - 1e-9) / (law.max_wheel_speed * C.CONTROL_TIMESTEP)
    # (cost, rank) as complex numbers, which numpy orders lexicographically: a run's best so far
    # (rank -1: none yet, so no candidate ties an inf best), and each candidate's bound.
    best = np.full(k, complex(np.inf, -1.0))
    ids = np.flatnonzero(legs[_THEN] < np.inf)  # inf: can never be clear
    if len(ids) == 0:
        return best.real, best.imag.astype(int)
    run, legs = ids // per, legs[:, ids]
    ranks = 1j * (ids % per)
    state = np.empty((5, len(ids)))  # rows x, y, yaw, steps so far + 1, bound on the cost
    state[:3] = robot[run].T
    state[3] = 1.0
    guard = _guarded(legs)
    state[4], done = _bound(legs, state, per_step, config)
    starts, counts = _segments(run)
    with np.errstate(over="ignore"):  # the law's |kappa|^lam may overflow: v -> 0, finite
        while True:
            key = state[4] + ranks
            if np.count_nonzero(done):  # the run's best, if cheaper (or as cheap and first)
                np.minimum.at(best, run[done], key[done])
            # Those that may still cost less, or as little and rank first (not the done ones).
            alive = key < best[run]
            n_alive = np.count_nonzero(alive)
            if n_alive == 0:
                break
            partial = n_alive < len(alive)
            if n_alive < 0.8 * len(alive):  # drop the others (now and then: it costs a pass)
                keep = np.flatnonzero(alive)
                run, ranks, legs, state = run[keep], ranks[keep], legs[:, keep], state[:, keep]
                starts, counts = _segments(run)
                partial = False
            # Step those whose bound is within _SLACK of their run's lowest.
            bound = np.where(alive, state[4], np.inf) if partial else state[4]
            go = bound <= np.repeat(np.minimum.reduceat(bound, starts), counts) + _SLACK
            if partial:
                go &= alive
            if np.count_nonzero(go) == len(go):
                state[:3] = _step(legs, state, law, guard)
                state[3] += 1.0
                state[4], done = _bound(legs, state, per_step, config)
            else:
                a = np.flatnonzero(go)
                la, sa = legs[:, a], state[:, a]
                sa[:3] = _step(la, sa, law, guard)
                sa[3] += 1.0
                sa[4], done_a = _bound(la, sa, per_step, config)
                state[:, a] = sa
                done = np.zeros(len(go), bool)
                done[a] = done_a
    return best.real, best.imag.astype(int)


def _segments(run: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, counts) of the runs of equal values in the sorted `run`."""
    starts = np.flatnonzero(np.concatenate([[True], run[1:] != run[:-1]]))
    return starts, np.diff(np.append(starts, len(run)))


def _bound(
    legs: np.ndarray, state: np.ndarray, per_step: float, config: PlannerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(bound, done) of legs in `state` (rows x, y, yaw, steps so far + 1): done, the cost;
    else a lower bound of it, inf where the leg touches the station or cannot end within
    max_steps. `per_step`: (a little less than) the steps per metre at full speed."""
    hit, done, r = _check(legs, state)
    # done: r < stop, so the floor is -1 and steps those so far; else at least one more
    steps = np.floor(np.maximum((r - legs[_STOP]) * per_step, -0.5)) + state[3]
    bound = (steps + legs[_FIRST]) + legs[_THEN]
    return np.where(hit | (steps > config.max_steps), np.inf, bound), done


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
