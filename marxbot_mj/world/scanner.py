"""The marXbot's 360-degree colour laser scanner, emulated with MuJoCo ray casts.

Index convention, used everywhere: ray i points at angle ``-pi + i*2pi/180`` in the robot frame,
so index 0 points backwards, index 90 straight ahead and indices run counter-clockwise seen from
above. Every scan is ``distance (..., 180) float32`` in metres and ``colour (..., 180, 3)
uint8`` RGB, 8 bits a channel as a camera reports it (`colour_to_float` gives [0, 1]). A ray that
hits nothing within 1.5 m reports exactly 1.5 m and grey (128, 128, 128).
"""

from __future__ import annotations

import mujoco
import mujoco.batch
import numpy as np

from marxbot_mj.world import constants as C

RAY_ANGLES = -np.pi + np.arange(C.SCAN_RAYS) * (2 * np.pi / C.SCAN_RAYS)
_COS, _SIN = np.cos(RAY_ANGLES), np.sin(RAY_ANGLES)
_MISS_COLOUR = np.asarray(C.SCAN_MISS_COLOUR)


def ray_directions(yaw: np.ndarray | float) -> np.ndarray:
    """World-frame unit directions (..., 180, 3) of the rays of robots with heading `yaw`."""
    yaw = np.asarray(yaw, dtype=np.float64)[..., None]
    c, s = np.cos(yaw), np.sin(yaw)  # rotate the fixed ray fan: 2 trig calls per robot, not 360
    out = np.zeros((*yaw.shape[:-1], C.SCAN_RAYS, 3))
    np.subtract(c * _COS, s * _SIN, out=out[..., 0])
    np.add(s * _COS, c * _SIN, out=out[..., 1])
    return out


def reach_radius(model: mujoco.MjModel) -> float:
    """Radius about the world's z axis of a cylinder holding every geom a horizontal ray can hit
    (all but planes, which such rays never meet): boxes by their corners, others by their
    bounding spheres. Geom poses are the model's, so the geoms must be static."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3)
    reach = 0.0
    for g in range(model.ngeom):
        kind, centre = model.geom_type[g], data.geom_xpos[g]
        if kind == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            points = centre + (corners * model.geom_size[g]) @ data.geom_xmat[g].reshape(3, 3).T
            reach = max(reach, float(np.max(np.hypot(points[:, 0], points[:, 1]))))
        else:
            reach = max(reach, float(np.hypot(*centre[:2]) + model.geom_rbound[g]))
    return reach


def rays_in_reach(
    poses: np.ndarray, reach: float, seen_within: float = C.SCAN_RANGE
) -> tuple[np.ndarray, np.ndarray]:
    """(robot, ray) indices, (K,) each, of the rays of robots at `poses` (N, 3) that pass within
    `reach` of the z axis closer than `seen_within` (the scanner's range), so may hit something
    there; every other ray misses. Each robot's rays form one window of ray indices about the
    bearing of the axis, one ray spacing wider on each side than it need be, to stay clear of
    rounding."""
    x, y, yaw = poses[:, 0], poses[:, 1], poses[:, 2]
    spacing = 2 * np.pi / C.SCAN_RAYS
    d = np.hypot(x, y)
    half = np.arcsin(np.minimum(reach / np.maximum(d, 1e-12), 1.0)) / spacing + 1.0
    centre = (np.arctan2(-y, -x) - yaw + np.pi) / spacing  # the axis's bearing, in ray indices
    first = np.floor(centre - half).astype(np.int64)
    count = np.minimum(np.floor(centre + half).astype(np.int64) - first + 1, C.SCAN_RAYS)
    count[d <= reach] = C.SCAN_RAYS  # inside the cylinder: rays in every direction may hit
    count[d - reach > seen_within] = 0  # everything is out of range
    robot = np.repeat(np.arange(len(poses)), count)
    within = np.arange(len(robot)) - np.repeat(np.cumsum(count) - count, count)
    return robot, (np.repeat(first, count) + within) % C.SCAN_RAYS


def ray_directions_of(yaw: np.ndarray, robot: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """(K, 3) the directions `ray_directions(yaw)[robot, ray]`, computed for those rays only."""
    c, s = np.cos(yaw)[robot], np.sin(yaw)[robot]
    out = np.zeros((len(robot), 3))
    np.subtract(c * _COS[ray], s * _SIN[ray], out=out[:, 0])
    np.add(s * _COS[ray], c * _SIN[ray], out=out[:, 1])
    return out


def geom_colours(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom + 1, 3) uint8 colour of every geom (its material's where it has one).

    The extra last row is the miss colour, so geom id -1 indexes it directly.
    """
    rgb = model.geom_rgba[:, :3].copy()
    has_material = model.geom_matid >= 0
    rgb[has_material] = model.mat_rgba[model.geom_matid[has_material], :3]
    return np.round(np.vstack([rgb, _MISS_COLOUR]) * 255).astype(np.uint8)


def colour_to_float(colour: np.ndarray) -> np.ndarray:
    """8-bit RGB -> float32 in [0, 1], the same values wherever it is done (dataset, policy)."""
    return np.asarray(colour, dtype=np.float32) / np.float32(255)


def scan_from_hits(
    distance: np.ndarray,
    geom_id: np.ndarray,
    colours: np.ndarray,
    colour_range: float = C.SCAN_RANGE,
) -> tuple[np.ndarray, np.ndarray]:
    """Turn raw ray hits (-1 for a miss) into the scanner's readings, clipped to its range.

    MuJoCo's cutoff skips geoms wholly beyond it but reports a partly-inside geom at its true
    distance, which can exceed the range: such hits count as misses. A hit beyond the range but
    within `colour_range` (Enki's scanner: any distance) reads the range with the hit's colour.
    """
    miss = (geom_id < 0) | (distance > C.SCAN_RANGE)
    out_distance = distance.astype(np.float32)
    out_distance[miss] = C.SCAN_RANGE
    unseen = (geom_id < 0) | (distance > colour_range)
    index = np.where(unseen, len(colours) - 1, geom_id)
    return out_distance, colours.take(index, axis=0)


_NOWHERE = np.array([0.0, 0.0, 1e3])  # padding rays start here and point up: they hit nothing
_UP = np.array([0.0, 0.0, 1.0])


class Scanner:
    """Casts the scans of any number of robots in the robot-free scene (`build_static_model`).

    Rays cast there give the hits of the full scene with the robot excluded and need no
    kinematics of the robot. Only the rays that can reach the station are cast
    (`rays_in_reach`, about 1 in 7), in equal shares by `nthread` simulations of one batch; the
    others are misses without casting. The dm_env task and the batched runner both scan here,
    so their scans are the same to the bit.
    """

    def __init__(self, static_model: mujoco.MjModel, nthread: int = 1):
        self.rays = mujoco.batch.Batch(static_model, nthread, nthread=nthread)
        self.reach = reach_radius(static_model)
        self.colours = geom_colours(static_model)

    def scan(
        self, poses: np.ndarray, heights: np.ndarray, colour_range: float = C.SCAN_RANGE
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scans of robots at `poses` (K, 3) whose root bodies stand at `heights` (K,) (m):
        distance (K, 180) float32, colour (K, 180, 3) uint8 (of surfaces within
        `colour_range`, which may exceed the 1.5 m distance range: see `scan_from_hits`)."""
        distance = np.full((len(poses), C.SCAN_RAYS), -1.0)
        geom_id = np.full((len(poses), C.SCAN_RAYS), -1, dtype=np.int32)
        robot, ray = rays_in_reach(poses, self.reach, max(colour_range, C.SCAN_RANGE))
        if len(robot):
            origins = np.empty((len(robot), 3))
            origins[:, :2] = poses[robot, :2]
            origins[:, 2] = heights[robot] + C.SCANNER_HEIGHT
            directions = ray_directions_of(poses[:, 2], robot, ray)
            distance[robot, ray], geom_id[robot, ray] = self._cast(origins, directions)
        return scan_from_hits(distance, geom_id, self.colours, colour_range)

    def _cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Hits of K rays, cast in equal shares by the ray batch's simulations (one a thread)."""
        k, sims = len(origins), self.rays.nsim
        share = -(-k // sims)
        points, vectors = np.tile(_NOWHERE, (sims * share, 1)), np.tile(_UP, (sims * share, 1))
        points[:k], vectors[:k] = origins, directions
        distance, geom_id = self.rays.ray(
            points.reshape(sims, share, 3), vectors.reshape(sims, share, 3), None, True, -1
        )
        return distance.reshape(-1)[:k], geom_id.reshape(-1)[:k]


# A miss's colour as the scan stores it (uint8 RGB).
MISS = np.round(np.asarray(C.SCAN_MISS_COLOUR) * 255).astype(np.uint8)


def sees_station(colour: np.ndarray) -> np.ndarray:
    """(N,) bool: the scans (N, 180, 3) show something (a hit has a colour; a miss is grey),
    which the expert's search asks (a blank scan is what a learner would see)."""
    return np.any(colour != MISS, axis=(1, 2))
