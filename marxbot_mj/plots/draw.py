"""Drawing primitives of the figures: station, robot, goal, scanner range, axes and files."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import BOXES, station_parts

DPI = 120
_RUN_COLOURS = "tab10"


def draw_station(
    ax: Axes,
    station: str,
    *,
    alpha: float = 1.0,
    zorder: float = 3,
    origin: Sequence[float] = (0.0, 0.0),
    scale: float = 1.0,
    size: float = 1.0,
) -> None:
    """The three boxes of the station, filled with their colours, outlined in black; `size`:
    the station scaled about its origin, as a scaled variant is (`--station-scale`). Drawn at
    (world - origin) * scale, for axes in another unit or centred elsewhere (e.g. mm from the
    goal)."""
    ox, oy = float(origin[0]), float(origin[1])
    for part in station_parts(station):
        box = (size * v for v in part.box)
        x0, x1, y0, y1 = ((v - o) * scale for v, o in zip(box, (ox, ox, oy, oy), strict=True))
        ax.add_patch(
            Rectangle(
                (x0, y0),
                x1 - x0,
                y1 - y0,
                facecolor=part.rgb,
                edgecolor="black",
                linewidth=0.6,
                alpha=alpha,
                zorder=zorder,
            )
        )


def draw_robot(
    ax: Axes,
    pose: Sequence[float],
    *,
    colour: Any = "black",
    filled: bool = False,
    alpha: float = 1.0,
    zorder: float = 4,
) -> None:
    """The robot body (radius 0.085 m) at pose (x, y, yaw) with a tick from centre to rim
    showing its heading."""
    x, y, yaw = (float(v) for v in pose[:3])
    face = colour if filled else "none"
    ax.add_patch(
        Circle(
            (x, y),
            C.ROBOT_RADIUS,
            facecolor=face,
            edgecolor=colour,
            linewidth=1.0,
            alpha=0.35 * alpha if filled else alpha,
            zorder=zorder,
        )
    )
    if filled:  # an outline on top of the translucent fill, so the rim stays crisp
        ax.add_patch(
            Circle(
                (x, y),
                C.ROBOT_RADIUS,
                facecolor="none",
                edgecolor=colour,
                linewidth=1.0,
                alpha=alpha,
                zorder=zorder,
            )
        )
    tip = (x + C.ROBOT_RADIUS * math.cos(yaw), y + C.ROBOT_RADIUS * math.sin(yaw))
    ax.plot([x, tip[0]], [y, tip[1]], color=colour, linewidth=1.4, alpha=alpha, zorder=zorder)


def draw_goal(
    ax: Axes,
    goal: Sequence[float],
    *,
    length: float = 1.5 * C.ROBOT_RADIUS,
    zorder: float = 6,
    label: str | None = "goal",
    colour: Any = "gold",
) -> None:
    """The goal pose: a star at the position and an arrow of `length` along the goal heading."""
    x, y, yaw = (float(v) for v in goal[:3])
    ax.annotate(
        "",
        xy=(x + length * math.cos(yaw), y + length * math.sin(yaw)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "->", "color": "black", "linewidth": 1.2},
        zorder=zorder,
    )
    ax.plot(
        [x],
        [y],
        marker="*",
        markersize=11,
        color=colour,
        markeredgecolor="black",
        linestyle="none",
        label=label,
        zorder=zorder,
    )


def draw_range(ax: Axes, xy: Sequence[float], *, colour: Any = "grey") -> None:
    """The scanner's 1.5 m range as a dashed circle around a position."""
    ax.add_patch(
        Circle(
            (float(xy[0]), float(xy[1])),
            C.SCAN_RANGE,
            facecolor="none",
            edgecolor=colour,
            linestyle="--",
            linewidth=0.7,
            alpha=0.45,
            zorder=1,
        )
    )


def xy_axes(ax: Axes, title: str) -> None:
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.3, alpha=0.5)


def fit_limits(ax: Axes, xy: np.ndarray, margin: float = 0.15) -> None:
    """Limits covering the points (n, 2) and the station, with a margin (m)."""
    boxes = BOXES
    xs = np.concatenate([xy[:, 0], boxes[:, 0], boxes[:, 1]])
    ys = np.concatenate([xy[:, 1], boxes[:, 2], boxes[:, 3]])
    ax.set_xlim(xs.min() - margin, xs.max() + margin)
    ax.set_ylim(ys.min() - margin, ys.max() + margin)


def run_colour(i: int, n: int) -> Any:
    """Distinct colours for up to 10 runs, a continuous map for more."""
    cmap = colormaps[_RUN_COLOURS if n <= 10 else "viridis"]
    return cmap(i % 10) if n <= 10 else cmap(i / max(n - 1, 1))


def xy_figure_height(xy: np.ndarray, width: float, margin: float) -> float:
    """A figure height (in) that fits an equal-aspect view of the points and the station."""
    boxes = BOXES
    dx = max(xy[:, 0].max(), boxes[:, 1].max()) - min(xy[:, 0].min(), boxes[:, 0].min())
    dy = max(xy[:, 1].max(), boxes[:, 3].max()) - min(xy[:, 1].min(), boxes[:, 2].min())
    return float(np.clip(width * (dy + 2 * margin) / (dx + 2 * margin) + 1.2, 4.0, 11.0))


def new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)  # explicit Agg canvas: PNG output without pyplot's global state
    return figure


def save(figure: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=DPI)
    return path
