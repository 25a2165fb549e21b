"""Station variants and distractor objects, as the world builds and the scanner sees them.

A `Variant` is what a model is compiled from besides the station: the station scaled about its
origin (`scale`) and `distractors` slots of objects. Each slot holds one mocap body per kind
(`KINDS`); a run places one of them and parks the others off the floor, so a run's layout
needs no recompilation. Horizontal rays meet these objects as vertical prisms, so their hits
are cast here in 2-D (`cast_boxes`, `cast_cylinders`), per run, whatever the backend; the
scanner's MuJoCo rays still see only the station (docs/ROBUSTNESS.md).

Palettes (`palette_colours`) repaint the station's parts per run, a colour lookup on its hits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from marxbot_mj.world import constants as C
from marxbot_mj.world import stations

SCALES = (0.9, 1.1)  # the sizes the experts still plan round safely (ours; measured)
MAX_DISTRACTORS = 6


@dataclass(frozen=True)
class Kind:
    name: str
    shape: str  # "box" or "cylinder"
    half: tuple[float, float, float]  # box: half sides; cylinder: radius, radius, half height

    @property
    def radius(self) -> float:
        """m from its axis to its farthest edge (its footprint's bounding circle)."""
        return math.hypot(*self.half[:2]) if self.shape == "box" else self.half[0]


# Sizes are ours: a crate, a bin and a piece the size of the station's back wall (painted in a
# station colour per run: the decoy). All are taller than the scanner (0.11 m).
KINDS = (
    Kind("box", "box", (0.08, 0.08, 0.15)),
    Kind("cylinder", "cylinder", (0.06, 0.06, 0.15)),
    Kind("decoy", "box", (0.05, 0.10, 0.20)),
)
PREFIX = "distractor"
_BOX = mujoco.mjtGeom.mjGEOM_BOX


def body_name(slot: int, kind: int) -> str:
    return f"{PREFIX}_{slot}_{KINDS[kind].name}"


def parked(slot: int, kind: int) -> np.ndarray:
    """(3,) where an unplaced body waits: off the floor (|x| > 4 m), a metre from any other."""
    return np.array([20.0 + len(KINDS) * slot + kind, 20.0, KINDS[kind].half[2]])


@dataclass(frozen=True)
class Variant:
    scale: float = 1.0
    distractors: int = 0

    def __post_init__(self) -> None:
        low, high = SCALES
        if not (isinstance(self.scale, int | float) and low <= self.scale <= high):
            raise ValueError(
                f"station scale must be a factor in [{low}, {high}], got {self.scale!r}: the "
                "experts plan round the reference station and stay clear of it only that far"
            )
        if not (isinstance(self.distractors, int) and 0 <= self.distractors <= MAX_DISTRACTORS):
            raise ValueError(
                f"distractors must be an integer in [0, {MAX_DISTRACTORS}], got "
                f"{self.distractors!r}"
            )

    @property
    def plain(self) -> bool:
        return self.scale == 1 and self.distractors == 0


def apply(spec: mujoco.MjSpec, variant: Variant | None, robot: bool = True) -> None:
    """Scale the station of `spec` and, with the robot there, add the distractors' bodies."""
    if variant is None or variant.plain:
        return
    if variant.scale != 1:
        for name in C.STATION_GEOMS:
            geom = spec.geom(name)
            geom.size = np.asarray(geom.size) * variant.scale
            geom.pos = np.asarray(geom.pos) * variant.scale
    if not robot:
        return  # the scanner casts the distractors itself; only the physics needs their bodies
    for slot in range(variant.distractors):
        for k, kind in enumerate(KINDS):
            body = spec.worldbody.add_body(name=body_name(slot, k), mocap=True, pos=parked(slot, k))
            shape = mujoco.mjtGeom.mjGEOM_CYLINDER if kind.shape == "cylinder" else _BOX
            # contype 2 / conaffinity 2: the chassis meets them, as it meets the station
            body.add_geom(type=shape, size=list(kind.half), contype=2, conaffinity=2,
                          rgba=[0.5, 0.5, 0.5, 1], friction=[0.2, 0.005, 0.0001])  # fmt: skip


def mocap_ids(model: mujoco.MjModel, distractors: int) -> np.ndarray:
    """(distractors, len(KINDS)) the mocap index of each slot's body of each kind; a model
    without them gets a ValueError saying how to build one."""
    ids = np.zeros((distractors, len(KINDS)), np.int64)
    for slot in range(distractors):
        for k in range(len(KINDS)):
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name(slot, k))
            if body < 0:
                raise ValueError(
                    f"the model has no body {body_name(slot, k)!r}: build it for the episode's "
                    "variant, scene.build_model(config.station, ..., variant=config.variant)"
                )
            ids[slot, k] = model.body_mocapid[body]
    return ids


def scale_of(model: mujoco.MjModel) -> float:
    """The station scale a compiled model was built with (from its back wall's size)."""
    back = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, C.STATION_GEOMS[2])
    x0, x1, _, _ = stations.BOXES[2]
    return float(round(model.geom_size[back, 0] * 2 / (x1 - x0), 9))


# --- palettes: the station's parts repainted (ours) --------------------------------------------


def _swapped(rgb: np.ndarray) -> np.ndarray:
    """The parts' colours cycled (arm +y takes arm -y's, arm -y the back's, the back arm +y's);
    a station of one colour has its colour's channels cycled instead (R, G, B -> G, B, R)."""
    if np.allclose(rgb, rgb[:1]):
        return rgb[:, [1, 2, 0]]
    return rgb[[1, 2, 0]]


PALETTES = {
    "reference": lambda rgb: rgb,
    "darker": lambda rgb: 0.8 * rgb,  # 20 % darker paint
    "lighter": lambda rgb: rgb + 0.2 * (1 - rgb),  # 20 % of the way to white
    "swapped": _swapped,
}


def palette_colours(station: str, palette: str) -> np.ndarray:
    """(3, 3) uint8 colours of the station's parts (C.STATION_GEOMS order) in `palette`, 8 bits a
    channel as the scanner reports them."""
    rgb = stations.get(station).colours
    return np.round(np.clip(PALETTES[palette](rgb), 0, 1) * 255).astype(np.uint8)


# --- 2-D ray casts against vertical prisms ------------------------------------------------------


def cast_boxes(
    origins: np.ndarray, directions: np.ndarray, centres: np.ndarray, yaws: np.ndarray,
    half: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """(N, R, B) distance along each of R horizontal rays (N, R, 2) from `origins` (N, 2) to
    each of B boxes (N, B, 2 centres, yaws, half sides), inf where it misses (or starts
    inside). The slab method in each box's frame."""
    c, s = np.cos(yaws)[:, None, :], np.sin(yaws)[:, None, :]  # (N, 1, B)
    rel = (origins[:, None, :] - centres)[:, None, :, :]  # (N, 1, B, 2)
    ox, oy = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    dx = c * directions[..., 0:1] + s * directions[..., 1:2]  # (N, R, B)
    dy = -s * directions[..., 0:1] + c * directions[..., 1:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        near, far = [], []
        for o, d, h in ((ox, dx, half[:, None, :, 0]), (oy, dy, half[:, None, :, 1])):
            t1, t2 = (-h - o) / d, (h - o) / d
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            parallel = d == 0  # then inside the slab or never
            inside = np.abs(o) <= h
            lo = np.where(parallel, np.where(inside, -np.inf, np.inf), lo)
            hi = np.where(parallel, np.where(inside, np.inf, -np.inf), hi)
            near.append(lo)
            far.append(hi)
    t_near, t_far = np.maximum(*near), np.minimum(*far)
    return np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)


def cast_cylinders(
    origins: np.ndarray, directions: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """(N, R, B) distance along unit horizontal rays to vertical cylinders (N, B, 2 centres,
    radii), inf where a ray misses (or starts inside)."""
    rel = (origins[:, None, :] - centres)[:, None, :, :]  # (N, 1, B, 2)
    b = directions[..., 0:1] * rel[..., 0] + directions[..., 1:2] * rel[..., 1]  # (N, R, B)
    cc = (rel**2).sum(-1) - radii[:, None, :] ** 2
    disc = b**2 - cc
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0) & (cc > 0) & (t > 0), t, np.inf)


def station_ray_distance(
    origins: np.ndarray, directions: np.ndarray, scale: float = 1.0
) -> np.ndarray:
    """(N, R) distance to the (scaled) station's boxes along horizontal rays, inf for a miss."""
    boxes = stations.BOXES * scale
    centres = np.stack([(boxes[:, 0] + boxes[:, 1]) / 2, (boxes[:, 2] + boxes[:, 3]) / 2], -1)
    half = np.stack([(boxes[:, 1] - boxes[:, 0]) / 2, (boxes[:, 3] - boxes[:, 2]) / 2], -1)
    n = len(origins)
    t = cast_boxes(origins, directions, np.broadcast_to(centres, (n, 3, 2)), np.zeros((n, 3)),
                   np.broadcast_to(half, (n, 3, 2)))  # fmt: skip
    return t.min(axis=-1)
