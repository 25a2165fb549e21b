"""The expert's parameters: the paper's gains in SI units, the robot's limits (read from
`world.constants`) and our additions, each marked. Validated on construction."""

from __future__ import annotations

from dataclasses import dataclass

from marxbot_mj.fields import check_value, validate
from marxbot_mj.world import constants as C


@dataclass(frozen=True)
class ExpertConfig:
    """Parameters of the expert. Defaults are the paper's values converted to SI units."""

    k1: float = 1.0  # paper, Sec. "Omniscient controller"
    k2: float = 3.0  # paper
    k3: float = 2.0  # paper; v <= k3 * r near the goal
    lam: float = 2.0  # paper (lambda)
    beta: float = 4e-5  # paper's 0.4 is in cm units; beta*|kappa|^2 with kappa in 1/m -> 0.4e-4
    v_max: float = C.MAX_WHEEL_SPEED  # m/s, Enki marXbot max speed
    axle: float = C.AXLE  # m, distance between the wheels (Enki DifferentialWheeled(15, ...))
    max_wheel_speed: float = C.MAX_WHEEL_SPEED  # m/s rim speed clamp (Enki)
    reverse_gear: bool = True  # Task 1 strip trick (paper); False for Task 2 ring goals
    strip_x: tuple[float, float] = (0.0, 0.3898)  # m, station frame: from station to goal x
    strip_half_width: float = C.ROBOT_RADIUS  # m, |y| bound of the strip
    # m; ours: once in reverse, stay in reverse until the robot is this far outside the strip
    # (0 = re-check the strip every step, as the paper did; it chatters at the goal).
    hysteresis: float = 0.05
    # Ours, off in the paper's law: when the straight line to the goal crosses the station
    # (boxes grown by detour_margin), steer to waypoints beside it instead (docs/EXPERT.md).
    detour: bool = False
    detour_margin: float = 0.09  # m: robot radius + 5 mm
    detour_front: tuple[float, float] = (0.35, 0.45)  # m: waypoint beside the opening (y mirrored)
    detour_back: tuple[float, float] = (-0.35, 0.40)  # m: waypoint beside the back wall
    detour_exit: tuple[float, float] = (0.9, 0.7)  # m: x of the waypoint straight out of the
    # cavity, and the x past which it is released (a robot in the cavity facing out in forward
    # gear cannot turn round between the arms)
    # Ours, off in the paper's law: enter the reverse gear only facing the goal heading (within
    # 90 deg), the overshoot it is meant for; a robot in the strip facing away drives out forwards
    # instead of reversing into the cavity.
    reverse_when_facing: bool = False

    def __post_init__(self) -> None:
        # The scalars by their rules; a subclass's own fields check themselves.
        validate(self, owner="ExpertConfig.", rules=_RULES)
        for name in ("detour_front", "detour_back", "detour_exit", "strip_x"):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        lo, hi = self.strip_x
        if not lo < hi:
            raise ValueError(f"ExpertConfig.strip_x must have x_min < x_max, got {self.strip_x!r}")


_POSITIVE = ("k1", "k2", "k3", "beta", "v_max", "axle", "max_wheel_speed", "strip_half_width",
             "detour_margin")  # fmt: skip
_RULES = {
    **dict.fromkeys(_POSITIVE, {"above": 0}),
    "lam": {"above": 1, "what": "a finite number (paper: lambda > 1)"},
    "hysteresis": {"low": 0},
}


def _pair(name: str, value: object) -> tuple[float, float]:
    """`value` as a pair of finite floats (x, y), or ValueError naming the field."""
    try:
        pair = tuple(check_value(f"ExpertConfig.{name}", v, float, {}) for v in value)  # type: ignore[union-attr]
    except TypeError as exc:
        raise ValueError(f"ExpertConfig.{name} must be a pair of numbers, got {value!r}") from exc
    if len(pair) != 2:
        raise ValueError(f"ExpertConfig.{name} must be a pair of numbers, got {value!r}")
    return pair
