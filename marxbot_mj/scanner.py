"""The marXbot's 360-degree colour laser scanner, emulated with MuJoCo ray casts.

Index convention, used everywhere: ray i points at angle ``-pi + i*2pi/180`` in the robot frame,
so index 0 points backwards, index 90 straight ahead and indices run counter-clockwise seen from
above. Every scan is ``distance (..., 180) float32`` in metres and ``colour (..., 180, 3)
float32`` RGB in [0, 1]. A ray that hits nothing within 1.5 m reports exactly 1.5 m and grey.
"""

from __future__ import annotations

import mujoco
import numpy as np

from marxbot_mj import constants as C

RAY_ANGLES = -np.pi + np.arange(C.SCAN_RAYS) * (2 * np.pi / C.SCAN_RAYS)
_COS, _SIN = np.cos(RAY_ANGLES), np.sin(RAY_ANGLES)
_MISS_COLOUR = np.asarray(C.SCAN_MISS_COLOUR, dtype=np.float32)


def ray_directions(yaw: np.ndarray | float) -> np.ndarray:
    """World-frame unit directions (..., 180, 3) of the rays of robots with heading `yaw`."""
    yaw = np.asarray(yaw, dtype=np.float64)[..., None]
    c, s = np.cos(yaw), np.sin(yaw)  # rotate the fixed ray fan: 2 trig calls per robot, not 360
    out = np.zeros((*yaw.shape[:-1], C.SCAN_RAYS, 3))
    np.subtract(c * _COS, s * _SIN, out=out[..., 0])
    np.add(s * _COS, c * _SIN, out=out[..., 1])
    return out


def geom_colours(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom + 1, 3) float32 colour of every geom (its material's where it has one).

    The extra last row is the miss colour, so geom id -1 indexes it directly.
    """
    rgb = model.geom_rgba[:, :3].copy()
    has_material = model.geom_matid >= 0
    rgb[has_material] = model.mat_rgba[model.geom_matid[has_material], :3]
    return np.vstack([rgb, _MISS_COLOUR]).astype(np.float32)


def scan_from_hits(
    distance: np.ndarray, geom_id: np.ndarray, colours: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Turn raw ray hits (-1 for a miss) into the scanner's readings, clipped to its range.

    MuJoCo's cutoff skips geoms wholly beyond it but reports a partly-inside geom at its true
    distance, which can exceed the range: such hits count as misses.
    """
    miss = (geom_id < 0) | (distance > C.SCAN_RANGE)
    out_distance = distance.astype(np.float32)
    out_distance[miss] = C.SCAN_RANGE
    index = np.where(miss, len(colours) - 1, geom_id)
    return out_distance, colours.take(index, axis=0)
