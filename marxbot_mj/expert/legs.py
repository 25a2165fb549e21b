"""The planner's roll-outs, one unicycle step of many legs at once (`marxbot_mj.expert.planner`
drives them): the law's and the unicycle's arithmetic over arrays of legs, bit for bit."""

from __future__ import annotations

import numpy as np

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import BOXES

# The planner's roll-outs, one unicycle step of many legs at once. Every value is computed by the
# same numpy operations, in the same order, as `law.unicycle_command`, `law.wheel_speeds` and
# `unicycle.arc_step` compute it for one pose (elementwise float64 arithmetic: bit for bit the
# same whichever legs share an array; the inputs of the transcendental functions are contiguous
# arrays, as there), so that the plans, and the datasets, stay as they were.
#
# A leg table has a column per leg and these rows: what a step needs of its target (its heading
# and reverse-gear flip as `unicycle_command` turns them, the sign of v), the stop distance, the
# clearance to keep, and the cost terms of `_search`. Poses are (3, K): rows x, y, yaw.
_TX, _TY, _TYAW, _FLIP, _SIGN, _STOP, _NEED, _FIRST, _THEN = range(9)
_R_EPS = 1e-12  # law._R_EPS: below it the law takes the goal heading as the line of sight
_SINC_EPS = np.finfo(np.float64).eps  # np.sinc's stand-in for 0
_TWO_PI = 2.0 * np.pi
_BOX_X0, _BOX_X1, _BOX_Y0, _BOX_Y1 = (np.ascontiguousarray(BOXES[:, [i]]) for i in range(4))
# The box round all three: a point farther from it (along x or y) than its clearance is farther
# from every box (exactly: each box's gap is at least that, hypot(a, b) >= a).
_ALL_X0, _ALL_X1 = BOXES[:, 0].min(), BOXES[:, 1].max()
_ALL_Y0, _ALL_Y1 = BOXES[:, 2].min(), BOXES[:, 3].max()


def _leg_table(
    target: np.ndarray,
    reverse: np.ndarray,
    stop: np.ndarray | float,
    need: np.ndarray | float,
    first: np.ndarray | float = 0.0,
    then: np.ndarray | float = 0.0,
) -> np.ndarray:
    target = np.asarray(target, dtype=float)
    if target.ndim != 2 or target.shape[1] != 3:
        raise ValueError(f"goal_pose must have shape (N, 3), got {target.shape}")
    if not np.isfinite(target).all():
        raise ValueError("robot_pose and goal_pose must be finite")
    reverse = np.broadcast_to(np.asarray(reverse, dtype=bool), target.shape[:1])
    legs = np.empty((9, len(target)))
    legs[_TX], legs[_TY] = target[:, 0], target[:, 1]
    legs[_FLIP] = np.where(reverse, np.pi, 0.0)
    legs[_TYAW] = target[:, 2] + legs[_FLIP]
    legs[_SIGN] = np.where(reverse, -1.0, 1.0)  # v * -1.0 is -v, bit for bit
    legs[_STOP], legs[_NEED], legs[_FIRST], legs[_THEN] = stop, need, first, then
    return legs


def _guarded(legs: np.ndarray) -> bool:
    """A leg goes on only while it is `stop` or more from its target: where every stop is above
    _R_EPS the law's guards against r -> 0 change nothing and are left out."""
    return not bool(np.all(legs[_STOP] > _R_EPS))


def _wrap(angle: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """`wrap_angle(angle, include_pi=True)` of a float64 array."""
    return np.subtract(np.pi, np.mod(np.pi - angle, _TWO_PI), out=out)


def _step(legs: np.ndarray, pose: np.ndarray, law: ExpertConfig, guard: bool | None) -> np.ndarray:
    """(3, K) poses after one control step of the legs from `pose` (rows x, y, yaw, ...).
    `guard`: whether some leg may be within _R_EPS of its target (None: look)."""
    c, limit, dt = law, law.max_wheel_speed, C.CONTROL_TIMESTEP
    n, yaw = pose.shape[1], pose[2]
    # polar_state
    d = legs[_TX : _TY + 1] - pose[:2]  # dx, dy
    r = np.hypot(d[0], d[1])
    sight = np.arctan2(d[1], d[0])
    if guard is None:
        guard = np.count_nonzero(r > _R_EPS) < n
    if guard:
        sight = np.where(r > _R_EPS, sight, legs[_TYAW])
    angles = np.empty((2, n))  # theta, delta
    np.subtract(legs[_TYAW], sight, out=angles[0])
    np.subtract(yaw + legs[_FLIP], sight, out=angles[1])
    theta, delta = _wrap(angles, out=angles)
    # _forward_law
    delta_hat = np.arctan(-c.k1 * theta)
    bracket = c.k2 * (delta - delta_hat) + (1.0 + c.k1 / (1.0 + (c.k1 * theta) ** 2)) * np.sin(
        delta
    )
    kappa = -bracket / (np.maximum(r, _R_EPS) if guard else r)
    slow = 1.0 + c.beta * np.abs(kappa) ** c.lam
    near = c.k3 * r
    v_curve = c.v_max / slow
    use_near = near <= v_curve
    v = np.minimum(near, v_curve) * legs[_SIGN]  # where(use_near, near, v_curve), signed
    omega = np.where(use_near, -c.k3 * bracket, kappa * v_curve)
    # wheel_speeds and clamp_keeping_curvature (np.clip is this minimum of a maximum)
    half = 0.5 * omega * c.axle
    wheels = np.empty((2, n))  # left, right
    np.subtract(v, half, out=wheels[0])
    np.add(v, half, out=wheels[1])
    peak = np.abs(wheels)
    peak = np.maximum(peak[0], peak[1])
    wheels *= limit / np.maximum(peak, limit)  # where(peak > limit, this, 1): limit / limit is 1
    np.minimum(np.maximum(wheels, -limit, out=wheels), limit, out=wheels)
    left, right = wheels
    # arc_step
    v = 0.5 * (left + right)
    turn = (right - left) / c.axle * dt
    u = np.pi * (turn / _TWO_PI)  # np.sinc(turn / 2 pi) = sin(u) / u
    if np.count_nonzero(u) < n:
        u = np.where(u != 0, u, _SINC_EPS)
    chord = v * dt * (np.sin(u) / u)
    mid = yaw + 0.5 * turn
    out = np.empty((3, n))
    np.cos(mid, out=out[0])
    np.sin(mid, out=out[1])
    out[:2] *= chord
    out[:2] += pose[:2]  # x + chord cos(mid), y + chord sin(mid)
    _wrap(yaw + turn, out=out[2])
    return out


def _check(legs: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hit, done, r) of the legs at `pose` (rows x, y, ...): closer to a station box than their
    clearance; else within `stop` of the target (`rollout`'s tests); the distance to it."""
    hit = _touches(pose[0], pose[1], legs[_NEED])
    d = pose[:2] - legs[_TX : _TY + 1]
    r = np.hypot(d[0], d[1])
    return hit, (r < legs[_STOP]) & ~hit, r


def _touches(x: np.ndarray, y: np.ndarray, need: np.ndarray) -> np.ndarray:
    """station_distance((x, y)) < need: the nearest of the boxes (rows here) is closer. Only the
    points within `need` of the boxes' bounding box are measured box by box (most roll-out
    poses are farther, and the box-by-box test was a large part of the planner's bound)."""
    out = np.maximum(np.maximum(_ALL_X0 - x, x - _ALL_X1), np.maximum(_ALL_Y0 - y, y - _ALL_Y1))
    close = out < need
    n_close = np.count_nonzero(close)
    if n_close == 0:
        return close
    if n_close < len(close) // 2:
        rows = np.flatnonzero(close)
        close[rows] = _touches_boxes(x[rows], y[rows], need[rows])
        return close
    return _touches_boxes(x, y, need)


def _touches_boxes(x: np.ndarray, y: np.ndarray, need: np.ndarray) -> np.ndarray:
    dx = np.maximum(np.maximum(_BOX_X0 - x, x - _BOX_X1), 0.0)
    dy = np.maximum(np.maximum(_BOX_Y0 - y, y - _BOX_Y1), 0.0)
    gap = np.hypot(dx, dy)
    return np.minimum(np.minimum(gap[0], gap[1]), gap[2]) < need
