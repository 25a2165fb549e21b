"""The docking stations, registered by name, each read from its MJCF file.

The one place Python learns a station's shape and colours: the expert, the task, the figures and
the recordings all take them from here (no mujoco needed, so figures can be drawn without it).
Boxes are (x_min, x_max, y_min, y_max) in the station (= world) frame, metres.

A station is an MJCF file (one in `mjcf/`, or any path) holding a body of the geoms named in
`constants.STATION_GEOMS`, and optionally one of its materials to paint every part with (a
one-colour variant of the same file). A new variant is a file and one `register(Station(...))`.
The experts plan round one shape, the reference station's (`BOXES`): a station of another shape
is refused until they take the shape from the station (its colours and file may differ freely).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marxbot_mj.registry import Registry
from marxbot_mj.world import constants as C
from marxbot_mj.world.assets import mjcf_dir

_LABELS = {"station_arm_left": "arm +y", "station_arm_right": "arm -y", "station_back": "back wall"}
REFERENCE_FILE = "docking_station.xml"  # the file mjcf/scene.xml includes


@dataclass(frozen=True)
class StationPart:
    """One box of the station."""

    name: str  # MJCF geom name
    label: str  # for people
    box: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max (m)
    rgb: tuple[float, float, float]  # in [0, 1], in the variant it was asked for


def _read(path: Path, material: str | None) -> tuple[tuple[StationPart, ...], float]:
    root = ET.parse(path).getroot()
    colours = {
        m.get("name", ""): tuple(float(v) for v in m.get("rgba", "").split()[:3])
        for m in root.iter("material")
    }
    if material is not None and material not in colours:
        raise ValueError(f"{path} has no material {material!r}: choose one of {sorted(colours)}")
    geoms = {g.get("name"): g for g in root.iter("geom")}
    missing = [name for name in C.STATION_GEOMS if name not in geoms]
    if missing:
        raise ValueError(f"{path} has no geoms named {', '.join(missing)}: a station needs them")
    parts, height = [], 0.0
    for name in C.STATION_GEOMS:
        geom = geoms[name]
        (x, y, z), (sx, sy, sz) = (
            [float(v) for v in geom.get(key, "").split()] for key in ("pos", "size")
        )
        # Rounded to the XML's precision, so that 0.03 - 0.20 is the -0.17 it stands for.
        box = tuple(round(v, 9) for v in (x - sx, x + sx, y - sy, y + sy))
        rgb = colours[material if material is not None else geom.get("material", "")]
        parts.append(StationPart(name, _LABELS[name], box, rgb))
        height = max(height, round(z + sz, 9))
    return tuple(parts), height


@dataclass(frozen=True)
class Station:
    name: str
    description: str  # one word for people: "monochrome"
    help: str  # one line for `--station`'s help
    mjcf: str = REFERENCE_FILE  # a file name in mjcf/, or a path
    material: str | None = None  # paint every part with this material of the file
    parts: tuple[StationPart, ...] = field(init=False, repr=False, compare=False)
    height: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        parts, height = _read(self.path, self.material)
        object.__setattr__(self, "parts", parts)
        object.__setattr__(self, "height", height)

    @property
    def path(self) -> Path:
        path = Path(self.mjcf)
        return path if path.is_absolute() else mjcf_dir() / path

    @property
    def boxes(self) -> np.ndarray:
        return np.array([part.box for part in self.parts])  # (3, 4), in C.STATION_GEOMS order

    @property
    def bounding_radius(self) -> float:
        """m from the station's origin to its farthest corner: the paper's 0.3048 m, from which
        the Task 1 goal and the Task 2 ring are set (`constants`, tied by a test)."""
        corners = self.boxes[:, [[0, 2], [0, 3], [1, 2], [1, 3]]]  # (3, 4, 2) x, y pairs
        return float(np.hypot(corners[..., 0], corners[..., 1]).max())

    @property
    def colours(self) -> np.ndarray:
        return np.array([part.rgb for part in self.parts])  # (3, 3) in [0, 1]


_REFERENCE = Station("poly", "polychrome", "red, green and yellow parts (the paper's polychrome)")
BOXES = _REFERENCE.boxes  # (3, 4): the shape the experts plan round
HEIGHT = _REFERENCE.height


def _check(station: Station) -> None:
    """A shape the experts do not know is refused."""
    if not np.array_equal(station.boxes, BOXES):
        raise ValueError(
            f"station {station.name!r} ({station.path}) has another shape than the reference "
            f"station's boxes {BOXES.tolist()}: the experts plan round that shape only"
        )


STATIONS: Registry[Station] = Registry("station", _check)
register, unregister, get, names = (
    STATIONS.register, STATIONS.unregister, STATIONS.get, STATIONS.names
)  # fmt: skip
register(Station("mono", "monochrome", "one colour (the paper's monochrome)",
                 material=C.STATION_MONO_MATERIAL))  # fmt: skip
register(_REFERENCE)


def check_station(station: str) -> str:
    """`station` if it is registered, else a ValueError naming the choices."""
    get(station)
    return station


def station_parts(station: str) -> list[StationPart]:
    """The three boxes of the station called `station`, with its colours."""
    return list(get(station).parts)


def identify(geom_rgb: np.ndarray) -> Station:
    """The registered station whose parts have these colours ((3, 3) in [0, 1], in
    C.STATION_GEOMS order), as a compiled model shows them."""
    for station in STATIONS:
        if np.allclose(station.colours, geom_rgb, atol=1e-6):
            return station
    raise ValueError(f"no registered station has the part colours {np.round(geom_rgb, 3).tolist()}")


def station_distance(xy: np.ndarray) -> np.ndarray:
    """(...,) distance (m) from points (..., 2) to the nearest station box (0 inside one)."""
    xy = np.asarray(xy, dtype=np.float64)
    distances = []
    for x0, x1, y0, y1 in BOXES:
        dx = np.maximum(np.maximum(x0 - xy[..., 0], xy[..., 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - xy[..., 1], xy[..., 1] - y1), 0.0)
        distances.append(np.hypot(dx, dy))
    return np.min(distances, axis=0)


def check_poses(poses: np.ndarray, name: str = "pose") -> None:
    """Refuse robot poses (N, 3) that are not finite, lie off the floor, or overlap the station
    (the floor and the station are the scene's only other geoms): a robot placed inside a box is
    shot out of it by the contact solver, or sinks under the floor."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    for x, y, yaw in poses[~np.all(np.isfinite(poses), axis=1)]:
        raise ValueError(f"{name} must be finite (x, y, yaw), got {(x, y, yaw)}")
    off = np.abs(poses[:, :2]).max(axis=1) > C.FLOOR_HALF_SIZE
    for x, y, _ in poses[off]:
        raise ValueError(
            f"{name} ({x:.3f}, {y:.3f}) is off the floor: |x| and |y| must be at most "
            f"{C.FLOOR_HALF_SIZE} m"
        )
    clearance = station_distance(poses[:, :2]) - C.ROBOT_RADIUS
    for (x, y, _), gap in zip(poses[clearance < 0], clearance[clearance < 0], strict=True):
        raise ValueError(
            f"{name} ({x:.3f}, {y:.3f}) overlaps the station: the robot's rim would be "
            f"{-gap * 1000:.1f} mm inside it (clearance {gap * 1000:.1f} mm; it must be >= 0)"
        )
