"""The omniscient expert: Park & Kuipers (2011) smooth control law, vectorised over runs.

Pure numpy, no physics. SI units throughout (metres, seconds, radians). The law as implemented,
its sign conventions and every deviation from the paper and the original code are in
`docs/EXPERT.md`.

Shapes: N is the number of runs. A pose is (x, y, yaw) in the world (= station) frame, so pose
arrays are (N, 3); a goal may also be one (3,) pose shared by every run.
"""

from __future__ import annotations

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import BOXES

__all__ = [
    "ExpertConfig",
    "Expert",
    "polar_state",
    "unicycle_command",
    "wheel_speeds",
    "in_strip",
]

# Below this distance the line of sight is undefined: we take the goal heading as the line of
# sight (theta = 0), so the law turns the robot on the spot towards the goal heading.
_R_EPS = 1e-12


def _poses(robot_pose: np.ndarray, goal_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated float arrays (N, 3) and (N, 3); a (3,) goal is broadcast to every run."""
    robot = np.asarray(robot_pose, dtype=float)
    goal = np.asarray(goal_pose, dtype=float)
    if robot.ndim != 2 or robot.shape[1] != 3:
        raise ValueError(f"robot_pose must have shape (N, 3), got {robot.shape}")
    if goal.shape == (3,):
        goal = np.broadcast_to(goal, robot.shape)
    if goal.shape != robot.shape:
        raise ValueError(f"goal_pose must have shape (3,) or {robot.shape}, got {goal.shape}")
    if not (np.isfinite(robot).all() and np.isfinite(goal).all()):
        raise ValueError("robot_pose and goal_pose must be finite")
    return robot, goal


def polar_state(
    robot_pose: np.ndarray, goal_pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Egocentric polar state of each robot relative to its goal pose.

    Args:
        robot_pose: (N, 3) robot (x, y, yaw).
        goal_pose: (N, 3) or (3,) goal (x, y, yaw).

    Returns:
        r: (N,) distance from the robot to the goal position, >= 0.
        theta: (N,) goal yaw minus the line-of-sight direction, in (-pi, pi].
        delta: (N,) robot yaw minus the line-of-sight direction, in (-pi, pi].

    The line of sight points from the robot to the goal position, angles are counter-clockwise
    positive. With these signs r' = -v cos(delta), theta' = v sin(delta)/r and
    delta' = omega + v sin(delta)/r (checked by simulation in tests/test_expert.py). At r = 0
    the line of sight is taken along the goal heading, so theta = 0.
    """
    robot, goal = _poses(robot_pose, goal_pose)
    dx = goal[:, 0] - robot[:, 0]
    dy = goal[:, 1] - robot[:, 1]
    r = np.hypot(dx, dy)
    sight = np.where(r > _R_EPS, np.arctan2(dy, dx), goal[:, 2])
    theta = wrap_angle(goal[:, 2] - sight, include_pi=True)
    delta = wrap_angle(robot[:, 2] - sight, include_pi=True)
    return r, theta, delta


def _forward_law(
    r: np.ndarray,
    theta: np.ndarray,
    delta: np.ndarray,
    config: ExpertConfig,
    *,
    clamp_before_division: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Forward-gear (v, omega), each (N,), from the polar state (each (N,)).

    `clamp_before_division` reproduces the original code's order, v = min(v_max, k3 r) /
    (1 + beta |kappa|^lam); it exists only to measure that deviation (docs/EXPERT.md).
    """
    c = config
    delta_hat = np.arctan(-c.k1 * theta)
    bracket = c.k2 * (delta - delta_hat) + (1.0 + c.k1 / (1.0 + (c.k1 * theta) ** 2)) * np.sin(
        delta
    )
    kappa = -bracket / np.maximum(r, _R_EPS)
    with np.errstate(over="ignore"):  # |kappa|^lam may overflow to inf: v -> 0, still finite
        slow = 1.0 + c.beta * np.abs(kappa) ** c.lam
    near = c.k3 * r
    if clamp_before_division:
        v = np.minimum(c.v_max, near) / slow
        omega = np.where(near < c.v_max, -c.k3 * bracket / slow, kappa * v)
        return v, omega
    v_curve = c.v_max / slow
    use_near = near <= v_curve
    v = np.where(use_near, near, v_curve)
    # omega = kappa * v; on the k3*r branch write it without 1/r so that r -> 0 stays finite.
    omega = np.where(use_near, -c.k3 * bracket, kappa * v_curve)
    return v, omega


def unicycle_command(
    robot_pose: np.ndarray,
    goal_pose: np.ndarray,
    config: ExpertConfig,
    reverse: np.ndarray,
    *,
    _clamp_before_division: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear and angular velocity commands of the law, before any wheel clamp.

    Args:
        robot_pose: (N, 3) robot (x, y, yaw).
        goal_pose: (N, 3) or (3,) goal (x, y, yaw).
        config: the law's parameters.
        reverse: (N,) bool (or a scalar bool); True runs the reverse gear: pi is added to the
            robot and goal headings, the law is evaluated, and v is negated (omega is kept, so
            the flipped heading turns the same way as the real one).

    Returns:
        v: (N,) m/s, omega: (N,) rad/s (counter-clockwise positive).
    """
    robot, goal = _poses(robot_pose, goal_pose)
    rev = np.broadcast_to(np.asarray(reverse, dtype=bool), robot.shape[:1])
    flip = np.where(rev, np.pi, 0.0)
    robot = robot.copy()
    goal = goal.copy()
    robot[:, 2] += flip
    goal[:, 2] += flip
    r, theta, delta = polar_state(robot, goal)
    v, omega = _forward_law(r, theta, delta, config, clamp_before_division=_clamp_before_division)
    return np.where(rev, -v, v), omega


def wheel_speeds(
    v: np.ndarray, omega: np.ndarray, config: ExpertConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Wheel rim speeds (left, right) of a differential drive, raw and clamped.

    Args:
        v: (N,) linear velocity, m/s.
        omega: (N,) angular velocity, rad/s.
        config: gives the axle length L and the rim speed limit.

    Returns:
        raw: (N, 2) (v - omega L/2, v + omega L/2) in m/s.
        clamped: (N, 2) raw scaled by one factor per run so that no wheel exceeds
            max_wheel_speed: v and omega shrink together and the path's curvature is kept.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    half = 0.5 * omega * config.axle
    raw = np.stack([v - half, v + half], axis=-1)
    return raw, clamp_keeping_curvature(raw, config.max_wheel_speed)


def clamp_keeping_curvature(wheels: np.ndarray, limit: float) -> np.ndarray:
    """(N, 2) wheel speeds scaled by one factor per row so that no wheel exceeds `limit`: v and
    omega shrink together and the path's curvature is kept (the expert's clamp)."""
    peak = np.abs(wheels).max(axis=-1, keepdims=True)
    scale = np.where(peak > limit, limit / np.maximum(peak, limit), 1.0)
    # The clip only removes rounding above the limit; the scale already enforces it.
    return np.clip(wheels * scale, -limit, limit)


def in_strip(robot_pose: np.ndarray, config: ExpertConfig, margin: float = 0.0) -> np.ndarray:
    """(N,) bool: robot position inside the reverse-gear strip grown by `margin` on each side.

    The strip is strip_x[0] <= x <= strip_x[1], |y| <= strip_half_width (station frame).
    """
    pose = np.asarray(robot_pose, dtype=float)
    x, y = pose[:, 0], pose[:, 1]
    lo, hi = config.strip_x
    return (x >= lo - margin) & (x <= hi + margin) & (np.abs(y) <= config.strip_half_width + margin)


# Station boxes as (x_min, y_min) and (x_max, y_max) corners: arm +y, arm -y, back wall.
_STATION_BOXES = BOXES
_BOX_LOW, _BOX_HIGH = _STATION_BOXES[:, [0, 2]], _STATION_BOXES[:, [1, 3]]


def segment_blocked(start: np.ndarray, end: np.ndarray, margin: float) -> np.ndarray:
    """(N,) bool: the segments start -> end, (N, 2) each, cross a station box grown by margin.

    The slab test (Liang-Barsky), vectorised over segments, boxes and axes at once.
    """
    p, d = start[:, None, :], (end - start)[:, None, :]  # (N, 1, 2) against (3, 2) boxes
    low, high = _BOX_LOW - margin, _BOX_HIGH + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (low - p) / d, (high - p) / d
    inside = (p >= low) & (p <= high)
    parallel = d == 0  # the segment never crosses this slab's edges: in it throughout or never
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    # The two axes' latest entry and earliest exit, and any box crossed: (N, 3) then (N,).
    entry = np.maximum(np.maximum(t_near[..., 0], t_near[..., 1]), 0.0)
    leave = np.minimum(np.minimum(t_far[..., 0], t_far[..., 1]), 1.0)
    return np.logical_or.reduce(entry <= leave, axis=1)


class Expert:
    """Stateful only for the reverse-gear hysteresis, one gear flag per run.

    Gear rule (only when config.reverse_gear): a run in forward gear switches to reverse when
    its robot is inside the strip; a run in reverse switches back to forward only when its
    robot is more than config.hysteresis outside the strip. With hysteresis = 0 this is the
    paper's "reverse while inside the strip", re-checked every step.
    """

    def __new__(cls, config: ExpertConfig | None = None) -> Expert:
        # A config subclass may name its own expert (e.g. the 'smooth' one), so that callers
        # that build `Expert(config)` (the batch runner) get the right one.
        impl = getattr(config, "expert_class", None) if cls is Expert else None
        return super().__new__(impl() if impl is not None else cls)

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = ExpertConfig() if config is None else config
        self._reverse: np.ndarray | None = None

    def reset(self, n_runs: int) -> None:
        """Start `n_runs` new runs, all in forward gear (the first call then checks the strip)."""
        if isinstance(n_runs, bool) or not isinstance(n_runs, (int, np.integer)) or n_runs < 0:
            raise ValueError(f"n_runs must be a non-negative int, got {n_runs!r}")
        self._reverse = np.zeros(int(n_runs), dtype=bool)
        self._side = np.zeros(int(n_runs))  # detour side (+1 / -1) while detouring, else 0
        self._exiting = np.zeros(int(n_runs), dtype=bool)  # driving straight out of the cavity

    def _require_reset(self) -> np.ndarray:
        """The gear flags, once `reset(n_runs)` has sized the expert's per-run state."""
        if self._reverse is None:
            raise RuntimeError("Expert.reset(n_runs) has not been called")
        return self._reverse

    def reset_slots(self, slots: np.ndarray) -> None:
        """New runs start in rows `slots`: forward gear, no detour side."""
        self._require_reset()[slots] = False
        self._side[slots] = 0.0
        self._exiting[slots] = False

    def keep_rows(self, rows: np.ndarray) -> None:
        """Keep the runs in `rows` only, in that order (the planner's roll-outs drop the runs
        that have ended; each run's command depends on its own row alone)."""
        self._reverse = self._require_reset()[rows]
        self._side, self._exiting = self._side[rows], self._exiting[rows]

    @property
    def reverse(self) -> np.ndarray:
        """(N,) bool copy of the gear flags used by the last call (True = reverse)."""
        return self._require_reset().copy()

    def __call__(
        self,
        robot_pose: np.ndarray,
        goal_pose: np.ndarray,
        active: np.ndarray | None = None,
        sees_station: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wheel speed commands for one control step.

        Args:
            robot_pose: (N, 3) robot (x, y, yaw), world = station frame.
            goal_pose: (N, 3) or (3,) goal pose.
            active: optional (N,) bool; rows that are not active keep their gear flag
                unchanged (their commands are still computed, with that flag).
            sees_station: optional (N,) bool, any scan ray hits the station; ignored by this
                law (the 'smooth' expert searches while it is False).

        Returns:
            raw: (N, 2) (left, right) wheel speeds in m/s before the clamp.
            clamped: (N, 2) the same, scaled to |wheel| <= max_wheel_speed (curvature kept).

        The first call after construction without `reset` resets to N runs.
        """
        robot, goal = _poses(robot_pose, goal_pose)
        n = robot.shape[0]
        if self._reverse is None:
            self.reset(n)
        assert self._reverse is not None
        if self._reverse.shape[0] != n:
            raise ValueError(f"Expert was reset for {self._reverse.shape[0]} runs, got {n} poses")
        target, gear = self._targets(robot, goal, active)
        v, omega = unicycle_command(robot, target, self.config, gear)
        return wheel_speeds(v, omega, self.config)

    def _targets(
        self, robot: np.ndarray, goal: np.ndarray, active: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(target, gear): the pose each run's law steers to this step (its goal, or a detour
        waypoint) and its gear, by the rules above; updates the flags of the `active` runs."""
        n = robot.shape[0]
        prev = self._reverse
        if self.config.reverse_gear:
            enter = in_strip(robot, self.config)
            if self.config.reverse_when_facing:
                goal_yaw = np.broadcast_to(goal, robot.shape)[:, 2]
                enter &= np.cos(robot[:, 2] - goal_yaw) > 0
            stay = in_strip(robot, self.config, self.config.hysteresis)
            gear = np.where(prev, stay, enter)
        else:
            gear = np.zeros(n, dtype=bool)
        if active is not None:
            mask = np.asarray(active, dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"active must have shape ({n},), got {mask.shape}")
            gear = np.where(mask, gear, prev)
        self._reverse = gear
        if self.config.detour:
            goal = self._detour_targets(robot, np.broadcast_to(goal, robot.shape), active, gear)
        return goal, gear

    def _detour_targets(
        self, robot: np.ndarray, goal: np.ndarray, active, reverse: np.ndarray
    ) -> np.ndarray:
        """The goal where the straight line to it is clear; else the front waypoint beside the
        station, or the back one where even that line is blocked. The side is kept per run from
        the step the detour starts, so a robot right behind the station does not dither. A robot
        in the cavity in forward gear first drives straight out to the exit waypoint."""
        cfg = self.config
        xy = robot[:, :2]
        back_wall, arm_front, arm_inner = (
            _STATION_BOXES[2, 1],
            _STATION_BOXES[0, 1],
            _STATION_BOXES[0, 2],
        )
        in_cavity = (
            (xy[:, 0] > back_wall)
            & (xy[:, 0] < arm_front)
            & (np.abs(xy[:, 1]) < arm_inner)
            & ~reverse
        )
        exiting = (self._exiting | in_cavity) & (xy[:, 0] < cfg.detour_exit[1])
        if active is not None:
            exiting = np.where(np.asarray(active, bool), exiting, self._exiting)
        self._exiting = exiting
        blocked = segment_blocked(xy, goal[:, :2], cfg.detour_margin)
        side = np.where(
            blocked, np.where(self._side != 0, self._side, np.where(xy[:, 1] < 0, -1.0, 1.0)), 0.0
        )
        if active is not None:
            side = np.where(np.asarray(active, bool), side, self._side)
        self._side = side
        target = np.array(goal, dtype=float)
        rows = np.flatnonzero(blocked)  # the waypoints of the runs that need one
        if len(rows):
            sign = np.where(side[rows] == 0, 1.0, side[rows])
            k = len(rows)
            front = np.column_stack(
                [np.full(k, cfg.detour_front[0]), sign * cfg.detour_front[1], np.zeros(k)]
            )
            back = np.column_stack(
                [np.full(k, cfg.detour_back[0]), sign * cfg.detour_back[1], np.zeros(k)]
            )
            front_blocked = segment_blocked(xy[rows], front[:, :2], cfg.detour_margin)
            target[rows] = np.where(front_blocked[:, None], back, front)
        target[exiting] = (cfg.detour_exit[0], 0.0, 0.0)
        return target
