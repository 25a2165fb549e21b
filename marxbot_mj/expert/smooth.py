"""The 'smooth' expert: Park-Kuipers far away, a smooth law that stops at the goal, a search.

`Expert(SmoothExpertConfig(...))` builds a `SmoothExpert` (the config names its expert), so the
batch runner needs no change. Per run and per step it picks one of four modes:

* FAR: the base law, Park-Kuipers with this config's gear and detour options (the 'clearance'
  expert's behaviour);
* NEAR: the near-goal law of `marxbot_mj.expert.near_goal` towards the goal, entered within
  near.radius_in of the goal (and |heading error| < near.heading_in), left beyond radius_out or
  heading_out (hysteresis, so no flip-flop on the boundary);
* BACKOFF: the same law towards a point behind the goal, entered when the robot has stalled
  beside the goal (|u| < stall_distance, |y| > stall_lateral), left on arrival there;
* SEARCH: the constant search command of `expert.search`, while the caller reports a blank
  scan (`sees_station` False) and the arc will bring the station into sight.

Everything else about the law, its tuning and its figures: docs/EXPERT.md.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, fields

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert, _poses, unicycle_command, wheel_speeds
from marxbot_mj.expert.near_goal import (
    NearGoalConfig,
    backoff_distance,
    distance_along_heading,
    goal_frame,
    in_corridor,
    near_goal_law,
)
from marxbot_mj.expert.planner import (
    BASE,
    WAYPOINT,
    PlannerConfig,
    clearance_needed,
    onward_costs,
    plan,
    waypoints,
)
from marxbot_mj.expert.search import SearchConfig, arc_sees_within
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import BOXES, station_distance

__all__ = [
    "SmoothExpertConfig",
    "SmoothExpert",
    "smooth_config",
    "FAR",
    "NEAR",
    "BACKOFF",
    "SEARCH",
    "TURN",
]

FAR, NEAR, BACKOFF, SEARCH, TURN = 0, 1, 2, 3, 4
_DRIFT = 0.003  # m closer to the station than its plan allows: plan again
# m past the Task 1 goal where the arms begin to flank a robot on the axis (1 cm to spare)
_ARMS = C.FIXED_GOAL[0] - (BOXES[0][1] + C.ROBOT_RADIUS + 0.01)


@dataclass(frozen=True)
class SmoothExpertConfig(ExpertConfig):
    """ExpertConfig (the base law far from the goal) plus the near-goal law and the search."""

    near: NearGoalConfig | None = NearGoalConfig()  # None: no near-goal law (for measuring)
    search: SearchConfig | None = SearchConfig()  # None: ignore sees_station
    planner: PlannerConfig | None = None  # None: the base law only, far from the goal

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.near is not None and not isinstance(self.near, NearGoalConfig):
            raise ValueError(f"SmoothExpertConfig.near must be a NearGoalConfig, got {self.near!r}")
        if self.search is not None and not isinstance(self.search, SearchConfig):
            raise ValueError(
                f"SmoothExpertConfig.search must be a SearchConfig or None, got {self.search!r}"
            )
        if self.planner is not None and not isinstance(self.planner, PlannerConfig):
            raise ValueError(
                f"SmoothExpertConfig.planner must be a PlannerConfig or None, got {self.planner!r}"
            )

    def base(self) -> ExpertConfig:
        """The base law alone, as a plain ExpertConfig."""
        return ExpertConfig(**{f.name: getattr(self, f.name) for f in fields(ExpertConfig)})

    def park_kuipers(self) -> ExpertConfig:
        """The plain Park-Kuipers law with this config's gains (the planner's legs)."""
        gains = ("k1", "k2", "k3", "lam", "beta", "v_max", "axle", "max_wheel_speed")
        return ExpertConfig(reverse_gear=False, **{name: getattr(self, name) for name in gains})

    def expert_class(self) -> type[Expert]:
        return SmoothExpert


# The near-goal law of the 'aligning' expert: a pursuit look-ahead of 50 cm instead of 1 cm, so
# that it barely steers towards the goal's axis, and a lean that fades at 3 cm/s instead of 1:
# the labels of a learner that sees the goal to ~1 cm, which the 1 cm pursuit would steer at
# offsets it only imagines (docs/results/README.md, "Labels a learner's noise cannot fool").
ALIGNING = {"lateral_length": 0.5, "steer_speed": 0.03}


def smooth_config(
    docking: bool, back_off: bool = True, replan_every: int = 0, aligning: bool = False
) -> SmoothExpertConfig:
    """The 'smooth' expert on a task whose goal is (`docking`, Task 1) or is not the docking pose
    in the cavity (Task 2). Task 1: the 'clearance' law far away, the near-goal law
    with the cavity corridor, the planner where the clearance law would touch the station, the
    search. Task 2: the planner (either gear) and the near-goal law; no search (docs/EXPERT.md:
    at 200 steps it costs 1.8 % of the ring-goal runs). `replan_every`: PlannerConfig's;
    `aligning`: the near-goal law with the ALIGNING look-ahead."""
    fixed = bool(docking)
    near = NearGoalConfig(corridor_start=_ARMS, corridor=C.FIXED_GOAL[0] if fixed else 0.0)
    if not back_off:  # a stall is never detected, so never backed off from
        near = dataclasses.replace(near, stall_lateral=1e9)  # m: never
    if aligning:
        near = dataclasses.replace(near, **ALIGNING)
    return SmoothExpertConfig(
        reverse_gear=fixed,
        detour=fixed,
        reverse_when_facing=fixed,
        near=near,
        planner=PlannerConfig(prefer_base=fixed, replan_every=int(replan_every)),
        search=SearchConfig() if fixed else None,
    )


class SmoothExpert(Expert):
    """Stateful per run: the base law's flags, the mode, the back-off point and the plan."""

    config: SmoothExpertConfig

    def __init__(self, config: SmoothExpertConfig | None = None) -> None:
        super().__init__(SmoothExpertConfig() if config is None else config)

    def reset(self, n_runs: int) -> None:
        super().reset(n_runs)
        n = int(n_runs)
        self._mode = np.full(n, FAR, dtype=np.int8)
        self._backoff = np.zeros(n)
        self._planned = np.zeros(n, bool)  # the leg below is valid
        self._leg = np.full(n, BASE, dtype=np.int8)  # planner.GOAL, BASE or WAYPOINT
        self._target = np.zeros((n, 3))
        self._leg_reverse = np.zeros(n, bool)
        self._floor = np.zeros(n)  # the clearance the plan keeps from the station
        self._age = np.zeros(n, np.int64)  # control steps since the leg was planned
        m = 0 if self.config.planner is None else len(waypoints(self.config.planner))
        self._onward = np.zeros((n, m))  # the planner's waypoint-to-goal costs ...
        self._onward_goal = np.full((n, 3), np.nan)  # ... for these goals

    def reset_slots(self, slots: np.ndarray) -> None:
        super().reset_slots(slots)
        self._mode[slots] = FAR
        self._backoff[slots] = 0.0
        self._planned[slots] = False
        self._leg[slots] = BASE

    def keep_rows(self, rows: np.ndarray) -> None:
        raise NotImplementedError("SmoothExpert keeps more per-run state than the base law's")

    @property
    def mode(self) -> np.ndarray:
        """(N,) int8 copy of the modes used by the last call (FAR, NEAR, BACKOFF, SEARCH)."""
        self._require_reset()
        return self._mode.copy()

    @property
    def reverse(self) -> np.ndarray:
        """(N,) bool: the last command came from a law in reverse gear (FAR runs only; the
        near-goal law and the search have no gear)."""
        gear = self._require_reset()
        legs = self._planned & (self._leg != BASE)
        return (self._mode == FAR) & np.where(legs, self._leg_reverse, gear)

    @property
    def leg(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the planned legs (kind (N,), target (N, 3), reverse (N,)) of FAR runs."""
        return self._leg.copy(), self._target.copy(), self._leg_reverse.copy()

    def __call__(
        self,
        robot_pose: np.ndarray,
        goal_pose: np.ndarray,
        active: np.ndarray | None = None,
        sees_station: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wheel speeds (raw, clamped), (N, 2) each, as `Expert.__call__`; `sees_station` (N,)
        bool, any scan ray hits the station (None: treated as all True)."""
        robot, goal = _poses(robot_pose, goal_pose)
        goal = np.ascontiguousarray(np.broadcast_to(goal, robot.shape))
        if self._reverse is None:
            self.reset(len(robot))
        mask = np.ones(len(robot), bool) if active is None else np.asarray(active, dtype=bool)
        x, y, th = goal_frame(robot, goal)
        mode, backoff = self._next_mode(x, y, th, robot, sees_station)
        self._mode = np.where(mask, mode, self._mode)
        self._backoff = np.where(mask, backoff, self._backoff)
        if self.config.planner is not None:
            self._replan(robot, goal, mask)
        raw, clamped = super().__call__(robot, goal, active)  # the base law; updates its flags
        if self.config.planner is not None:
            legs = self._leg != BASE
            v, omega = unicycle_command(robot, self._target, self.config, self._leg_reverse)
            leg_raw, leg_clamped = wheel_speeds(v, omega, self.config)
            raw = np.where(legs[:, None], leg_raw, raw)
            clamped = np.where(legs[:, None], leg_clamped, clamped)
        mode, v, omega = self._mode, np.zeros(len(robot)), np.zeros(len(robot))
        if self.config.near is not None:
            target_x = np.where(mode == BACKOFF, -self._backoff, 0.0)
            v, omega = near_goal_law(x, y, th, target_x, self.config.near)
        if self.config.search is not None:
            c = self.config.search
            v = np.where(mode == SEARCH, c.v, np.where(mode == TURN, 0.0, v))
            omega = np.where(mode == SEARCH, c.omega, np.where(mode == TURN, c.turn, omega))
        near_raw, near_clamped = wheel_speeds(v, omega, self.config)
        own = (mode != FAR)[:, None]
        return np.where(own, near_raw, raw), np.where(own, near_clamped, clamped)

    def _replan(self, robot: np.ndarray, goal: np.ndarray, mask: np.ndarray) -> None:
        """Plan the next leg of FAR runs that have none, or that hand over at a waypoint; runs in
        another mode drop their plan (they plan again when they are FAR once more)."""
        cfg = self.config
        far = mask & (self._mode == FAR)
        self._planned &= far | ~mask
        passed = (self._leg == WAYPOINT) & (
            np.hypot(*(robot[:, :2] - self._target[:, :2]).T) < cfg.planner.handover
        )
        # The physics may depart from the roll-out near the station: plan again from there.
        clearance = station_distance(robot[:, :2])
        drifted = clearance < self._floor - _DRIFT
        every = cfg.planner.replan_every
        due = (self._age >= every) if every else np.zeros(len(robot), bool)
        self._age += mask
        rows = np.flatnonzero(far & (~self._planned | passed | drifted | due))
        if len(rows) == 0:
            return
        base = cfg.base() if cfg.planner.prefer_base else None
        law = cfg.park_kuipers()
        # What depends on the goal alone is kept, and computed only for the rows that need it.
        onward = functools.partial(self._onward_for, goal, rows, law)
        leg, target, reverse, _ = plan(robot[rows], goal[rows], law, cfg.planner, base, onward)
        self._leg[rows], self._target[rows], self._leg_reverse[rows] = leg, target, reverse
        self._planned[rows], self._age[rows] = True, 1
        self._floor[rows] = clearance_needed(clearance[rows], cfg.planner.margin)
        Expert.reset_slots(self, rows[leg == BASE])  # the base law starts afresh, as rolled out

    def _onward_for(
        self, goal: np.ndarray, rows: np.ndarray, law: ExpertConfig, which: np.ndarray
    ) -> np.ndarray:
        """The planner's onward costs to the goals of `rows[which]`, computed once per goal, bit
        for bit (a goal's costs do not depend on the other goals computed with it)."""
        rows = rows[which]
        kept = self._onward_goal[rows].view(np.int64) == goal[rows].view(np.int64)
        new = rows[~np.all(kept, axis=1)]
        if len(new):
            bits = np.ascontiguousarray(goal[new]).view(np.dtype((np.void, 24)))[:, 0]
            _, first, inverse = np.unique(bits, return_index=True, return_inverse=True)
            costs = onward_costs(goal[new[first]], law, self.config.planner)
            self._onward[new] = costs[inverse.ravel()]
            self._onward_goal[new] = goal[new]
        return self._onward[rows]

    def _next_mode(
        self,
        x: np.ndarray,
        y: np.ndarray,
        th: np.ndarray,
        robot: np.ndarray,
        sees_station: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The mode of each run this step, and its back-off distance (0 unless BACKOFF)."""
        mode, backoff = np.full(len(x), FAR, dtype=np.int8), np.zeros(len(x))
        if self.config.near is not None:
            mode, backoff = self._near_mode(x, y, th)
        if self.config.search is not None and sees_station is not None:
            blank = ~np.asarray(sees_station, dtype=bool)
            if blank.shape != x.shape:
                raise ValueError(f"sees_station must have shape {x.shape}, got {blank.shape}")
            # Search where the arc will see the station (once searching, keep on until it
            # does); elsewhere turn on the spot until it will.
            search = blank & (self._mode == SEARCH)
            check = np.flatnonzero(blank & ~search)
            search[check] = arc_sees_within(robot[check], self.config.search)
            turn = blank & ~search
            check = np.flatnonzero(turn)
            turn[check] = _some_heading_sees(robot[check], self.config.search)
            mode = np.where(search, SEARCH, np.where(turn, TURN, mode)).astype(np.int8)
        return mode, np.where(mode == BACKOFF, backoff, 0.0)

    def _near_mode(
        self, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """FAR, NEAR or BACKOFF from the goal-frame pose and the last mode (hysteresis)."""
        c, prev = self.config.near, self._mode
        r, turn = np.hypot(x, y), np.abs(th)
        was_near = (prev == NEAR) | (prev == BACKOFF)
        near = in_corridor(x, y, c) | np.where(
            was_near,
            (r < c.radius_out) & (turn < c.heading_out),
            (r < c.radius_in) & (turn < c.heading_in),
        )
        stalled = (np.abs(distance_along_heading(x, y, th, 0.0)) < c.stall_distance) & (
            np.abs(y) > c.stall_lateral
        )
        backoff = np.where(prev == BACKOFF, self._backoff, backoff_distance(y, c))
        arrived = np.abs(distance_along_heading(x, y, th, -backoff)) < c.stall_distance
        backing = near & np.where(prev == BACKOFF, ~arrived, stalled)
        return np.where(backing, BACKOFF, np.where(near, NEAR, FAR)).astype(np.int8), backoff


def _some_heading_sees(robot: np.ndarray, search: SearchConfig, headings: int = 12) -> np.ndarray:
    """(K,) bool: from some of `headings` headings the search arc would see the station within
    its horizon (else the robot is too far for turning to help: it docks until it sees)."""
    k = len(robot)
    turned = np.repeat(robot, headings, axis=0)
    turned[:, 2] = np.tile(np.arange(headings) * 2 * np.pi / headings, k)
    return arc_sees_within(turned, search).reshape(k, headings).any(axis=1)
