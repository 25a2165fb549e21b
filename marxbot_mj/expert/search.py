"""The 'smooth' expert's search while the station is out of sight (docs/EXPERT.md, Part 2).

A learned controller that sees a blank scan (all rays miss) has nothing to steer by: it can
only output one constant command, which drives a circle. The expert shows that circle. A circle
through the start can never bring the station into sight from some headings (those whose circle
curves away: every point of it is then at least as far from the station as the start), so the
omniscient expert predicts, on the exact circle, whether the arc brings the station within scan
range within `horizon` steps, and searches only where it does (elsewhere it drives its docking
law until the station comes into sight).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marxbot_mj.fields import validate
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_distance

__all__ = ["SearchConfig", "arc_positions", "arc_sees_within"]


@dataclass(frozen=True)
class SearchConfig:
    """The constant search command (v, omega) and the horizon of the sight prediction."""

    v: float = 0.3 / (1 + 0.5 * C.AXLE / 1.0)  # m/s: a 1 m circle, outer wheel at the limit
    omega: float = 0.3 / (1 + 0.5 * C.AXLE / 1.0)  # rad/s (counter-clockwise)
    horizon: int = 40  # control steps
    sight_margin: float = 0.02  # m inside the scan range, for the prediction only
    turn: float = 2 * C.MAX_WHEEL_SPEED / C.AXLE  # rad/s on the spot (4), where the arc would
    # not bring the station into sight within the horizon

    def __post_init__(self) -> None:
        validate(self, owner="SearchConfig.", rules={"horizon": {"low": 1},
                                                     "sight_margin": {"low": 0}})  # fmt: skip


def arc_positions(robot_pose: np.ndarray, v: float, omega: float, times: np.ndarray) -> np.ndarray:
    """(N, T, 2) positions after holding (v, omega) for each of `times` (T,) seconds, exactly."""
    yaw = robot_pose[:, 2:3]
    turn = omega * times[None, :]
    chord = v * times[None, :] * np.sinc(turn / (2 * np.pi))  # exact arc, smooth at omega = 0
    heading = yaw + 0.5 * turn
    return np.stack(
        [
            robot_pose[:, 0:1] + chord * np.cos(heading),
            robot_pose[:, 1:2] + chord * np.sin(heading),
        ],
        axis=-1,
    )


def arc_sees_within(
    robot_pose: np.ndarray, config: SearchConfig, dt: float = C.CONTROL_TIMESTEP
) -> np.ndarray:
    """(N,) bool: holding the search command brings the station within scan range (less the
    margin) at some control step within the horizon."""
    times = dt * np.arange(1, config.horizon + 1)
    xy = arc_positions(np.asarray(robot_pose, dtype=float), config.v, config.omega, times)
    return (station_distance(xy) < C.SCAN_RANGE - config.sight_margin).any(axis=1)
