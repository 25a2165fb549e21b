"""Station variants and distractors in an episode (docs/ROBUSTNESS.md): each run's palette and
distractor layout, drawn from its own streams, and the scan as that run's world shows it.

* The scale is part of the compiled model (`variant(config)`, one model per episode config).
* A palette is a lookup on the station's hits: each part's colour replaced by the run's.
* Distractors are placed per run off the expert's way: its path from the run's start, driven
  on the exact unicycle before the run (`expert_path`), kept a margin clear of them, so the
  expert (which plans on the true poses, as if they were not there) never meets them. Their
  hits are cast in 2-D and merged with the station's, nearer first; the expert searches on the
  station's hits alone.

Station contact counts the station only: touching a distractor is not a station contact.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from marxbot_mj.episode.perturbations import Perturbations, stream
from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.expert.unicycle import arc_step
from marxbot_mj.world import constants as C
from marxbot_mj.world import stations
from marxbot_mj.world import variants as W
from marxbot_mj.world.scanner import MISS, ray_directions

if TYPE_CHECKING:
    from marxbot_mj.episode.rules import EpisodeConfig

PLACE_RADIUS = 2.0  # m about the station's origin: distractors lie within it (ours)
STATION_GAP = 2 * C.ROBOT_RADIUS + 0.05  # m a distractor keeps from the station (ours)
PATH_MARGIN = 0.25  # m between the robot's rim on the expert's path and a distractor (ours)
TRIES = 200  # placements tried per distractor before it is left parked
# Box and bin colours (ours): far from the no-hit grey and from the stations' colours.
NEUTRAL = np.array([[230, 230, 230], [60, 60, 60], [40, 80, 200], [140, 90, 50]], np.uint8)
DECOY = next(k for k, kind in enumerate(W.KINDS) if kind.name == "decoy")


def variant(config: Perturbations) -> W.Variant:
    """What the episode's model is compiled from besides its station."""
    return W.Variant(config.station_scale, config.distractors)


@dataclass(frozen=True)
class Layout:
    """One run's distractors, a row per slot."""

    kinds: np.ndarray  # (D,) int index into world.variants.KINDS; -1: left parked
    centres: np.ndarray  # (D, 2) m
    yaws: np.ndarray  # (D,) rad
    colours: np.ndarray  # (D, 3) uint8


def run_palette(station: str, palette: str, seed: int, run: int) -> np.ndarray | None:
    """(3, 3) uint8 the run's part colours, or None where they are the station's own."""
    if palette == "reference":  # the default: no lookup at all
        return None
    if palette not in W.PALETTES:  # 'random': one of the palettes, from the run's stream
        names = list(W.PALETTES)
        palette = names[int(stream(seed, run, "station_palette").integers(len(names)))]
    colours = W.palette_colours(station, palette)
    return None if np.array_equal(colours, W.palette_colours(station, "reference")) else colours


def expert_path(
    expert: ExpertConfig, start: np.ndarray, goal: np.ndarray, max_steps: int, colour_range: float
) -> np.ndarray:
    """(T, 2) the expert's positions from `start` to `goal` on the exact unicycle, every control
    step until it has been at the goal 10 steps or `max_steps` pass (a batch of one, so the same
    for a run however it is batched). The station counts as seen within `colour_range`. Kept
    (`_path`): the learner and the expert of a robustness cell play the same runs."""
    key = (expert, tuple(map(float, start)), tuple(map(float, goal)), max_steps, colour_range)
    return _path(*key)


@functools.lru_cache(maxsize=4096)
def _path(expert: ExpertConfig, start: tuple, goal: tuple, max_steps: int, colour_range: float):
    law = Expert(expert)
    law.reset(1)
    pose, goal = np.asarray(start, float)[None].copy(), np.asarray(goal, float)[None]
    points, at_goal = [pose[0, :2].copy()], 0
    for _ in range(max_steps):
        sees = stations.station_distance(pose[:, :2]) < colour_range
        _, command = law(pose, goal, np.array([True]), sees_station=sees)
        pose = arc_step(pose, command, C.AXLE, C.CONTROL_TIMESTEP)
        points.append(pose[0, :2].copy())
        at_goal = at_goal + 1 if np.hypot(*(pose[0, :2] - goal[0, :2])) < 0.01 else 0
        if at_goal > C.STEPS_AFTER_GOAL:
            break
    return np.array(points)


def place(
    config: EpisodeConfig, seed: int, run: int, start: np.ndarray, goal: np.ndarray,
    palette: np.ndarray | None,
) -> Layout | None:  # fmt: skip
    """The run's distractors, from its own stream: each a kind and a colour, then positions
    uniform over the PLACE_RADIUS disc, tried until one is clear of the expert's path, the
    station, the goal, the floor's edge and the others (else it stays parked)."""
    n = config.distractors
    if not n:
        return None
    rng = stream(seed, run, "distractors")
    path = expert_path(config.expert_config, start, goal, config.max_steps, config.colour_range)
    path = np.vstack([path, np.asarray(goal)[None, :2]])
    scale = config.station_scale
    parts = W.palette_colours(config.station, "reference") if palette is None else palette
    kinds, centres = np.full(n, -1), np.zeros((n, 2))
    yaws, colours = np.zeros(n), np.zeros((n, 3), np.uint8)
    for slot in range(n):
        kind = int(rng.integers(len(W.KINDS)))
        shade = int(rng.integers(len(NEUTRAL) * len(parts)))
        colours[slot] = parts[shade % len(parts)] if kind == DECOY else NEUTRAL[shade % 4]
        radius = W.KINDS[kind].radius
        for _ in range(TRIES):
            r, bearing, yaw = rng.uniform(size=3)
            angle = 2 * math.pi * bearing
            xy = PLACE_RADIUS * math.sqrt(r) * np.array([math.cos(angle), math.sin(angle)])
            clear = (
                np.abs(xy).max() <= C.FLOOR_HALF_SIZE - radius - 0.05
                and np.hypot(*(path - xy).T).min() >= radius + C.ROBOT_RADIUS + PATH_MARGIN
                and scale * stations.station_distance(xy / scale) >= radius + STATION_GAP
                and all(
                    np.hypot(*(xy - centres[j])) >= radius + W.KINDS[kinds[j]].radius + 0.05
                    for j in range(slot) if kinds[j] >= 0
                )
            )  # fmt: skip
            if clear:
                kinds[slot], centres[slot], yaws[slot] = kind, xy, 2 * math.pi * yaw
                break
    return Layout(kinds, centres, yaws, colours)


def mocap_poses(layout: Layout, ids: np.ndarray, nmocap: int) -> tuple[np.ndarray, np.ndarray]:
    """(nmocap, 3) positions and (nmocap, 4) quaternions of the distractors' bodies (`ids`:
    `world.variants.mocap_ids`): the run's placed, the others parked."""
    pos, quat = np.zeros((nmocap, 3)), np.tile([1.0, 0, 0, 0], (nmocap, 1))
    for slot in range(ids.shape[0]):
        for k in range(len(W.KINDS)):
            pos[ids[slot, k]] = W.parked(slot, k)
        kind = layout.kinds[slot]
        if kind >= 0:
            pos[ids[slot, kind]] = [*layout.centres[slot], W.KINDS[kind].half[2]]
            half = layout.yaws[slot] / 2
            quat[ids[slot, kind]] = [math.cos(half), 0, 0, math.sin(half)]
    return pos, quat


def _repaint(colour: np.ndarray, station: str, palettes: np.ndarray) -> np.ndarray:
    """Colours (K, 180, 3) with each station part's colour replaced by the row's (K, 3, 3)."""
    reference = W.palette_colours(station, "reference")
    masks = [(colour == part).all(-1) for part in reference]  # before any is replaced
    out = colour.copy()
    for j, mask in enumerate(masks):
        out = np.where(mask[..., None], palettes[:, None, j], out)
    return out


def _distractor_hits(poses: np.ndarray, layouts: list[Layout]) -> tuple[np.ndarray, ...]:
    """(K, 180) the nearest distractor's distance along each ray (inf: none), its colour."""
    kinds = np.stack([lay.kinds for lay in layouts])  # (K, D)
    centres = np.stack([lay.centres for lay in layouts])
    yaws = np.stack([lay.yaws for lay in layouts])
    colours = np.stack([lay.colours for lay in layouts])
    half = np.array([kind.half[:2] for kind in W.KINDS])[np.maximum(kinds, 0)]  # (K, D, 2)
    shape = np.array([kind.shape == "box" for kind in W.KINDS])[np.maximum(kinds, 0)]
    origins, directions = poses[:, :2], ray_directions(poses[:, 2])[..., :2]
    t = np.where(
        shape[:, None, :],
        W.cast_boxes(origins, directions, centres, yaws, half),
        W.cast_cylinders(origins, directions, centres, half[..., 0]),
    )
    t = np.where(kinds[:, None, :] >= 0, t, np.inf)
    nearest = t.argmin(-1)  # (K, 180)
    rows = np.arange(len(t))[:, None]
    return np.take_along_axis(t, nearest[..., None], -1)[..., 0], colours[rows, nearest]


def see(
    distance: np.ndarray, colour: np.ndarray, poses: np.ndarray, rows: np.ndarray,
    config: EpisodeConfig, noises: list,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Scans (N, 180), (N, 180, 3) of the station alone, cast from `poses` (N, 3), as the
    running `rows`' worlds show them: repainted, distractors merged in (new arrays; the same
    ones where nothing changes). `noises[i]` carries row i's palette and layout."""
    if not config.distractors and config.station_palette == "reference":
        return distance, colour  # the usual case: no loop over the slots on every step
    painted = [i for i in rows if noises[i] is not None and noises[i].palette is not None]
    placed = [i for i in rows if noises[i] is not None and noises[i].layout is not None]
    if not painted and not placed:
        return distance, colour
    distance, colour = distance.copy(), colour.copy()
    if painted:
        palettes = np.stack([noises[i].palette for i in painted])
        colour[painted] = _repaint(colour[painted], config.station, palettes)
    if placed:
        t, hue = _distractor_hits(poses[placed], [noises[i].layout for i in placed])
        d_s, c_s = distance[placed], colour[placed]
        seen = (c_s != MISS).any(-1)
        t_s = np.where(d_s < C.SCAN_RANGE, d_s, np.inf)
        beyond = seen & (d_s >= C.SCAN_RANGE)  # a coloured hit past the range: how far?
        if beyond.any():
            p = poses[placed]
            far = W.station_ray_distance(p[:, :2], ray_directions(p[:, 2])[..., :2],
                                         config.station_scale)  # fmt: skip
            t_s = np.where(beyond, far, t_s)
        wins = t < t_s
        shown = wins & (t <= config.colour_range)
        distance[placed] = np.where(wins, np.minimum(t, C.SCAN_RANGE), d_s).astype(np.float32)
        colour[placed] = np.where(shown[..., None], hue, np.where(wins[..., None], MISS, c_s))
    return distance, colour
