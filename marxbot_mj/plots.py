"""The paper's figures (matplotlib, PNG) from dataset folders; never imports torch or mujoco.

Two entry points:

* `plot_dataset(dataset_dir)` — the data-generation figures of one dataset (expert or learned
  closed loop): initial and final positions, position heat map, time to goal, errors and
  position over time, and the demo trajectories when the starts are a demo set.
* `plot_comparison(expert_dir, learned_dir, out_dir)` — the same run set driven by two policies.

Figures are drawn on `matplotlib.figure.Figure` objects with an Agg canvas, never through
`pyplot`, so no global backend or figure registry is touched (safe inside other programs).

Time-resolved statistics (`error_bands`) are free of survivor bias: a run ends 1 s after it
reaches the goal, so a plain per-step median over the runs still going would be computed over
ever fewer (slow, bad) runs. Instead every finished run holds its final value until the longest
run ends.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from marxbot_mj import constants as C
from marxbot_mj.dataset import Dataset

QUANTILES = (0.10, 0.25, 0.50, 0.75, 0.90)  # rows of `error_bands`: decile, quartile, median, ...
DPI = 120
HEATMAP_CELL = 0.02  # m, side of a heat-map cell
LOG_FLOOR = 1e-6  # m or rad: errors below it are drawn at it on log axes
FIGURES_DIR = "figures"
# Station parts in STATION_BOXES order, as named in mjcf/docking_station.xml.
_PART_LABELS = ("arm +y", "arm -y", "back wall")
_RUN_COLOURS = "tab10"
PolicySet = tuple[str, Dataset, Any]  # (label, dataset, colour) of one policy in a figure


# --------------------------------------------------------------------------- station geometry


@dataclass(frozen=True)
class StationPart:
    """One box of the docking station, world frame."""

    name: str  # MJCF geom name
    label: str  # for people
    box: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max (m)
    rgb: tuple[float, float, float]  # in [0, 1]


def _mjcf_file(name: str) -> Path:
    """An MJCF file, installed or in the source tree (model.mjcf_dir needs mujoco: not here)."""
    for package in ("marxbot_mj.mjcf", "mjcf"):
        try:
            path = Path(str(resources.files(package))) / name
        except ModuleNotFoundError:
            continue
        if path.exists():
            return path
    return Path(__file__).resolve().parent.parent / "mjcf" / name


def _material_colours() -> dict[str, tuple[float, float, float]]:
    """Material name -> RGB from docking_station.xml, so colours have one source of truth."""
    root = ET.parse(_mjcf_file("docking_station.xml")).getroot()
    colours = {}
    for material in root.iter("material"):
        r, g, b, *_ = (float(v) for v in material.get("rgba", "0.5 0.5 0.5 1").split())
        colours[material.get("name", "")] = (r, g, b)
    return colours


def _geom_materials() -> dict[str, str]:
    root = ET.parse(_mjcf_file("docking_station.xml")).getroot()
    return {g.get("name", ""): g.get("material", "") for g in root.iter("geom")}


def station_parts(station: str) -> list[StationPart]:
    """The three station boxes with their colours in the 'mono' or 'poly' variant."""
    if station not in C.STATIONS:
        raise ValueError(f"unknown station {station!r}: choose one of {', '.join(C.STATIONS)}")
    colours, materials = _material_colours(), _geom_materials()
    parts = []
    for name, label, box in zip(C.STATION_GEOMS, _PART_LABELS, C.STATION_BOXES, strict=True):
        material = C.STATION_MONO_MATERIAL if station == "mono" else materials[name]
        parts.append(StationPart(name, label, box, colours[material]))
    return parts


# --------------------------------------------------------------------------- drawing helpers


def draw_station(
    ax: Axes,
    station: str,
    *,
    alpha: float = 1.0,
    zorder: float = 3,
    origin: Sequence[float] = (0.0, 0.0),
    scale: float = 1.0,
) -> None:
    """The three boxes of the station, filled with their colours, outlined in black. Drawn at
    (world - origin) * scale, for axes in another unit or centred elsewhere (e.g. mm from the
    goal)."""
    ox, oy = float(origin[0]), float(origin[1])
    for part in station_parts(station):
        x0, x1, y0, y1 = ((v - o) * scale for v, o in zip(part.box, (ox, ox, oy, oy), strict=True))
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
        color="gold",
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


def _xy_axes(ax: Axes, title: str) -> None:
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.3, alpha=0.5)


def _fit_limits(ax: Axes, xy: np.ndarray, margin: float = 0.15) -> None:
    """Limits covering the points (n, 2) and the station, with a margin (m)."""
    boxes = np.array(C.STATION_BOXES)
    xs = np.concatenate([xy[:, 0], boxes[:, 0], boxes[:, 1]])
    ys = np.concatenate([xy[:, 1], boxes[:, 2], boxes[:, 3]])
    ax.set_xlim(xs.min() - margin, xs.max() + margin)
    ax.set_ylim(ys.min() - margin, ys.max() + margin)


def _run_colour(i: int, n: int) -> Any:
    """Distinct colours for up to 10 runs, a continuous map for more."""
    cmap = colormaps[_RUN_COLOURS if n <= 10 else "viridis"]
    return cmap(i % 10) if n <= 10 else cmap(i / max(n - 1, 1))


def _xy_figure_height(xy: np.ndarray, width: float, margin: float) -> float:
    """A figure height (in) that fits an equal-aspect view of the points and the station."""
    boxes = np.array(C.STATION_BOXES)
    dx = max(xy[:, 0].max(), boxes[:, 1].max()) - min(xy[:, 0].min(), boxes[:, 0].min())
    dy = max(xy[:, 1].max(), boxes[:, 3].max()) - min(xy[:, 1].min(), boxes[:, 2].min())
    return float(np.clip(width * (dy + 2 * margin) / (dx + 2 * margin) + 1.2, 4.0, 11.0))


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)  # explicit Agg canvas: PNG output without pyplot's global state
    return figure


def _save(figure: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=DPI)
    return path


# --------------------------------------------------------------------------- statistics


def hold_final(values_per_run: Sequence[np.ndarray], length: int | None = None) -> np.ndarray:
    """(runs, T): run i's values (T_i,) followed by its last value up to T, where T is the
    longest run's length or `length` (at least that long), so that two sets share a time axis."""
    if not values_per_run:
        raise ValueError("hold_final needs at least one run")
    longest = max(len(v) for v in values_per_run)
    if length is not None and length < longest:
        raise ValueError(f"length {length} is shorter than the longest run ({longest} steps)")
    held = np.empty((len(values_per_run), longest if length is None else length))
    for i, values in enumerate(values_per_run):
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 1 or len(values) == 0:
            raise ValueError(f"run {i}: expected a non-empty (T,) array, got shape {values.shape}")
        held[i, : len(values)] = values
        held[i, len(values) :] = values[-1]
    return held


def error_bands(errors_per_run: Sequence[np.ndarray], length: int | None = None) -> np.ndarray:
    """(5, T) quantiles over runs at every step, rows in QUANTILES order (10, 25, 50, 75, 90 %).

    A finished run holds its final value until the longest run ends (or until `length` steps),
    so the statistics at a late step are over all runs, not only the slow survivors.
    """
    return np.quantile(hold_final(errors_per_run, length), QUANTILES, axis=0)


def _longest_run(datasets: Sequence[Dataset]) -> int:
    """Steps of the longest run over all datasets."""
    return max(int(np.diff(ds.episode_ends, prepend=0).max()) for ds in datasets)


def _per_run(ds: Dataset, key: str) -> list[np.ndarray]:
    """A step key split into runs: list of (T_i, ...) arrays."""
    values = ds.steps(keys=[key])[key]
    return np.split(values, ds.episode_ends[:-1])


def _final_offsets(ds: Dataset) -> np.ndarray:
    """(runs, 2) final position minus goal position (m)."""
    return ds.runs["final_pose"][:, :2] - ds.runs["goal_pose"][:, :2]


def _station(ds: Dataset) -> str:
    return str(ds.config.get("station", "mono"))


def _initial_poses(ds: Dataset) -> str:
    return str(ds.config.get("initial_poses", "uniform"))


def _describe(ds: Dataset) -> str:
    """'60 runs, mono station' for titles."""
    return f"{ds.num_runs} runs, {_station(ds)}chrome station"


def _reached_text(ds: Dataset) -> str:
    reached = int(ds.runs["reached"].sum())
    return f"{reached} of {ds.num_runs} reached the goal"


# --------------------------------------------------------------------------- single panels


def _plot_initial(ax: Axes, ds: Dataset) -> None:
    """Initial poses as arrows coloured by time to goal; misses as red crosses."""
    initial = ds.runs["initial_pose"]
    seconds = ds.runs["steps_to_goal"] * C.CONTROL_TIMESTEP
    reached = ds.runs["reached"]
    draw_station(ax, _station(ds))
    arrow = 0.12
    u, v = arrow * np.cos(initial[:, 2]), arrow * np.sin(initial[:, 2])
    if reached.any():
        quiver = ax.quiver(
            initial[reached, 0],
            initial[reached, 1],
            u[reached],
            v[reached],
            seconds[reached],
            cmap="viridis",
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.004,
            zorder=4,
        )
        ax.figure.colorbar(quiver, ax=ax, label="time to reach the goal (s)", shrink=0.8)
    if (~reached).any():
        ax.plot(
            initial[~reached, 0],
            initial[~reached, 1],
            "x",
            color="red",
            markersize=7,
            label="never reached (20 s)",
            zorder=5,
        )
    for goal in np.unique(ds.runs["goal_pose"], axis=0):
        draw_goal(ax, goal, label=None)
    ax.plot(
        [], [], marker="*", color="gold", markeredgecolor="black", linestyle="none", label="goal"
    )
    _xy_axes(ax, f"Initial poses (arrow: heading; {_reached_text(ds)})")
    _fit_limits(ax, initial[:, :2])
    ax.legend(loc="upper right", fontsize=8)


def _zoom_half_width(offsets_mm: np.ndarray) -> float:
    """Half-width (mm) of the final-position view: the closest 90 % of runs and at least 3 mm,
    so one far miss does not shrink the cluster at the goal to a dot."""
    extent = np.abs(offsets_mm).max(axis=1)
    return max(3.0, 1.25 * float(np.quantile(extent, 0.9, method="lower")))


def _plot_finals(ax: Axes, sets: Sequence[PolicySet]) -> None:
    """Final positions (dots) of one or more datasets in mm from the goal, zoomed on it; runs
    outside the view are drawn on its edge as hollow triangles.

    Each run is placed relative to its own goal (Task 2 goals differ); the station is drawn
    relative to the first run's goal, which is every run's goal in Task 1.
    """
    first = sets[0][1]
    goal = first.runs["goal_pose"][0]
    offsets_mm = [_final_offsets(ds) * 1000 for _, ds, _ in sets]
    half = _zoom_half_width(np.concatenate(offsets_mm))
    draw_station(ax, _station(first), alpha=0.8, origin=goal[:2], scale=1000)
    ax.add_patch(
        Circle(
            (0, 0),
            C.GOAL_POSITION_TOLERANCE * 1000,
            facecolor="none",
            edgecolor="black",
            linestyle=":",
            linewidth=1.0,
            zorder=5,
            label="1 mm tolerance",
        )
    )
    draw_goal(ax, (0.0, 0.0, goal[2]), length=0.3 * half, zorder=5)
    for (label, ds, colour), offset in zip(sets, offsets_mm, strict=True):
        median = np.median(np.hypot(offset[:, 0], offset[:, 1]))
        inside = np.abs(offset).max(axis=1) <= half
        ax.plot(
            offset[inside, 0],
            offset[inside, 1],
            "o",
            color=colour,
            alpha=0.6,
            markersize=4,
            linestyle="none",
            zorder=7,
            label=f"{label}: median {median:.3g} mm from the goal ({ds.num_runs} runs)",
        )
        if (~inside).any():
            far = offset[~inside]  # pulled in along its own direction, onto the edge
            edge = far * (0.97 * half / np.abs(far).max(axis=1, keepdims=True))
            ax.plot(
                edge[:, 0],
                edge[:, 1],
                "^",
                markerfacecolor="none",
                color=colour,
                markersize=7,
                linestyle="none",
                zorder=7,
                label=f"{label}: {int((~inside).sum())} farther, drawn on the edge",
            )
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x − x_goal (mm)")
    ax.set_ylabel("y − y_goal (mm)")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    # "best": the view is centred on the goal, so any fixed corner may hide runs.
    ax.legend(loc="best", fontsize=8, framealpha=0.9)


def _heatmap_counts(ds: Dataset, edges: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    xy = ds.steps(keys=["robot_pose"])["robot_pose"][:, :2]
    counts, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=edges)
    return counts


def _heatmap_edges(datasets: Sequence[Dataset]) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges (m) on a HEATMAP_CELL grid covering every visited position and the station."""
    boxes = np.array(C.STATION_BOXES)
    lo = np.array([boxes[:, 0].min(), boxes[:, 2].min()])
    hi = np.array([boxes[:, 1].max(), boxes[:, 3].max()])
    for ds in datasets:
        xy = ds.steps(keys=["robot_pose"])["robot_pose"][:, :2]
        lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
    lo = np.floor(lo / HEATMAP_CELL - 2) * HEATMAP_CELL
    hi = np.ceil(hi / HEATMAP_CELL + 2) * HEATMAP_CELL
    half = HEATMAP_CELL / 2  # so that arange includes the upper edge
    x_edges = np.arange(lo[0], hi[0] + half, HEATMAP_CELL)
    y_edges = np.arange(lo[1], hi[1] + half, HEATMAP_CELL)
    return x_edges, y_edges


def _plot_heatmap(
    ax: Axes, ds: Dataset, edges: tuple[np.ndarray, np.ndarray], norm: LogNorm, title: str
) -> Any:
    counts = _heatmap_counts(ds, edges)
    image = ax.pcolormesh(
        edges[0], edges[1], np.ma.masked_equal(counts, 0).T, cmap="magma_r", norm=norm, zorder=1
    )
    draw_station(ax, _station(ds), alpha=0.9)
    draw_goal(ax, ds.runs["goal_pose"][0], label=None)
    _xy_axes(ax, title)
    ax.set_xlim(edges[0][0], edges[0][-1])
    ax.set_ylim(edges[1][0], edges[1][-1])
    return image


def _heatmap_norm(datasets: Sequence[Dataset], edges: tuple[np.ndarray, np.ndarray]) -> LogNorm:
    peak = max(float(_heatmap_counts(ds, edges).max()) for ds in datasets)
    return LogNorm(vmin=1, vmax=max(peak, 2))


def _plot_time_to_goal(ax: Axes, sets: Sequence[PolicySet]) -> None:
    """Histogram(s) of the time to first reach the goal, reached runs only (misses in legend)."""
    longest = _longest_run([ds for _, ds, _ in sets])
    edges = np.arange(0, longest * C.CONTROL_TIMESTEP + 0.5, 0.5)
    for label, ds, colour in sets:
        seconds = ds.runs["steps_to_goal"][ds.runs["reached"]] * C.CONTROL_TIMESTEP
        median = f", median {np.median(seconds):.1f} s" if len(seconds) else ""
        ax.hist(
            seconds,
            bins=edges,
            color=colour,
            alpha=0.55 if len(sets) > 1 else 0.85,
            edgecolor=colour,
            histtype="stepfilled",
            label=f"{label}: {_reached_text(ds)}{median}",
        )
    ax.set_xlabel("time to first reach the goal (s)  [1 mm, 0.5°]")
    ax.set_ylabel("runs per 0.5 s bin")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc="upper right", fontsize=8)


def _band(ax: Axes, bands: np.ndarray, colour: Any, label: str) -> None:
    """Median line, interquartile and interdecile fills over time (s)."""
    t = np.arange(bands.shape[1]) * C.CONTROL_TIMESTEP
    ax.fill_between(
        t, bands[0], bands[4], color=colour, alpha=0.15, linewidth=0, label=f"{label}: 10–90 %"
    )
    ax.fill_between(
        t, bands[1], bands[3], color=colour, alpha=0.35, linewidth=0, label=f"{label}: 25–75 %"
    )
    ax.plot(t, bands[2], color=colour, linewidth=1.6, label=f"{label}: median")


_ERROR_KEYS = (
    ("position_error", "distance to the goal (m)", C.GOAL_POSITION_TOLERANCE),
    ("heading_error", "heading error (rad)", C.GOAL_HEADING_TOLERANCE),
)


def _plot_errors(figure: Figure, sets: Sequence[PolicySet]) -> None:
    """2 x 2: distance and heading error over time, linear (top) and log (bottom) scale."""
    axes = figure.subplots(2, 2, sharex=True)
    length = _longest_run([ds for _, ds, _ in sets])  # both policies on one time axis
    for column, (key, ylabel, tolerance) in enumerate(_ERROR_KEYS):
        for label, ds, colour in sets:
            bands = error_bands(_per_run(ds, key), length)
            _band(axes[0, column], bands, colour, label)
            # An exact zero has no place on a log axis: draw it at LOG_FLOOR, far below tolerance.
            _band(axes[1, column], np.maximum(bands, LOG_FLOOR), colour, label)
        for row in range(2):
            ax = axes[row, column]
            ax.set_ylabel(ylabel + (" — log" if row else ""))
            ax.grid(True, linewidth=0.3, alpha=0.5)
        axes[1, column].set_yscale("log")
        axes[1, column].axhline(
            tolerance, color="black", linestyle=":", linewidth=1.0, label="goal tolerance"
        )
        axes[1, column].set_xlabel("time (s)")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[1, 1].legend(loc="lower left", fontsize=7)
    counts = ", ".join(f"{label} {ds.num_runs} runs" for label, ds, _ in sets)
    figure.suptitle(
        f"Error over time ({counts}): median, 25–75 % and 10–90 % of runs.\n"
        "Finished runs hold their final value until the longest run ends (no survivor bias).",
        fontsize=10,
    )


def _plot_positions_over_time(figure: Figure, ds: Dataset) -> None:
    """x and y (m) over time as bands, finished runs holding their final position."""
    poses = _per_run(ds, "robot_pose")
    axes = figure.subplots(2, 1, sharex=True)
    for ax, column, name in zip(axes, (0, 1), ("x", "y"), strict=True):
        _band(ax, error_bands([p[:, column] for p in poses]), "tab:blue", name)
        ax.axhline(
            ds.runs["goal_pose"][0, column],
            color="black",
            linestyle=":",
            linewidth=1.0,
            label=f"goal {name}",
        )
        ax.set_ylabel(f"{name} (m)")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("time (s)")
    figure.suptitle(
        f"Position in world coordinates over time ({_describe(ds)}): median, 25–75 %, 10–90 %.\n"
        "Finished runs hold their final position until the longest run ends.",
        fontsize=10,
    )


def _plot_trajectories(ax: Axes, ds: Dataset, runs: Sequence[int], *, ranges: bool) -> None:
    """Each run a coloured path; the robot drawn at its start (outline) and end (filled)."""
    poses = _per_run(ds, "robot_pose")
    draw_station(ax, _station(ds))
    points = [ds.runs["initial_pose"][:, :2]]
    for k, i in enumerate(runs):
        colour = _run_colour(k, len(runs))
        path = poses[i]
        points.append(path[:, :2])
        if ranges:
            draw_range(ax, path[0], colour=colour)
        ax.plot(
            path[:, 0],
            path[:, 1],
            color=colour,
            linewidth=1.3,
            zorder=3,
            label=f"run {i}" if len(runs) <= 10 else None,
        )
        draw_robot(ax, path[0], colour=colour)
        draw_robot(ax, ds.runs["final_pose"][i], colour=colour, filled=True)
    draw_goal(ax, ds.runs["goal_pose"][runs[0]], label=None)
    _fit_limits(ax, np.concatenate(points), margin=0.2)
    if len(runs) <= 10:
        ax.legend(loc="best", fontsize=7, ncols=2)


def _trajectory_runs(ds: Dataset, limit: int = 10) -> list[int]:
    """All runs of a demo set; else the first `limit` (the figure stays readable)."""
    n = ds.num_runs if _initial_poses(ds).startswith("demo") else min(limit, ds.num_runs)
    return list(range(n))


# --------------------------------------------------------------------------- dataset figures


def _figure_initial_final(ds: Dataset, out: Path) -> Path:
    figure = _new_figure(13, 6)
    left, right = figure.subplots(1, 2, width_ratios=(1.25, 1))
    _plot_initial(left, ds)
    _plot_finals(right, [("final", ds, "tab:blue")])
    right.set_title("Final positions (zoomed on the goal)", fontsize=10)
    figure.suptitle(f"Initial and final positions ({_describe(ds)})", fontsize=11)
    return _save(figure, out / "initial_final_positions.png")


def _figure_heatmap(ds: Dataset, out: Path) -> Path:
    figure = _new_figure(8, 7)
    ax = figure.subplots()
    edges = _heatmap_edges([ds])
    title = f"Positions heat map: all {ds.num_steps} control steps of {_describe(ds)}"
    image = _plot_heatmap(ax, ds, edges, _heatmap_norm([ds], edges), title)
    figure.colorbar(
        image, ax=ax, label=f"control steps per {HEATMAP_CELL * 100:.0f} cm cell", shrink=0.8
    )
    return _save(figure, out / "position_heatmap.png")


def _figure_time_to_goal(ds: Dataset, out: Path) -> Path:
    figure = _new_figure(8, 5)
    ax = figure.subplots()
    _plot_time_to_goal(ax, [("runs", ds, "tab:blue")])
    ax.set_title(f"Time to reach the goal ({_describe(ds)}; misses not counted)", fontsize=10)
    return _save(figure, out / "time_to_goal.png")


def _figure_errors(ds: Dataset, out: Path) -> Path:
    figure = _new_figure(12, 8)
    _plot_errors(figure, [("runs", ds, "tab:blue")])
    return _save(figure, out / "errors_over_time.png")


def _figure_positions(ds: Dataset, out: Path) -> Path:
    figure = _new_figure(10, 7)
    _plot_positions_over_time(figure, ds)
    return _save(figure, out / "position_over_time.png")


def _figure_demo(ds: Dataset, out: Path) -> Path:
    xy = ds.steps(keys=["robot_pose"])["robot_pose"][:, :2]
    figure = _new_figure(9, _xy_figure_height(xy, 8, 0.2))
    ax = figure.subplots()
    _plot_trajectories(ax, ds, list(range(ds.num_runs)), ranges=False)
    _xy_axes(
        ax,
        f"Trajectories from the {_initial_poses(ds)} starts ({_describe(ds)}; "
        f"{_reached_text(ds)})\nrobot outline: start, filled: end; tick: heading",
    )
    return _save(figure, out / "demo_trajectories.png")


def plot_dataset(dataset_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write the data-generation figures of one dataset as PNGs; return their paths.

    Into `out_dir`, default `dataset_dir/figures/`: initial_final_positions, position_heatmap,
    time_to_goal, errors_over_time, position_over_time and, for demo-* starts,
    demo_trajectories.
    """
    ds = Dataset.open(dataset_dir)
    if ds.num_runs == 0:
        raise ValueError(f"{dataset_dir} holds no complete run to plot")
    out = Path(out_dir) if out_dir is not None else Path(dataset_dir) / FIGURES_DIR
    paths = [
        _figure_initial_final(ds, out),
        _figure_heatmap(ds, out),
        _figure_time_to_goal(ds, out),
        _figure_errors(ds, out),
        _figure_positions(ds, out),
    ]
    if _initial_poses(ds).startswith("demo"):
        paths.append(_figure_demo(ds, out))
    return paths


# --------------------------------------------------------------------------- comparison figures


_POLICY_COLOURS = ("tab:blue", "tab:orange")


def check_same_runs(a: Dataset, b: Dataset) -> None:
    """Raise ValueError unless both datasets start the same runs from the same poses."""
    if a.num_runs != b.num_runs:
        raise ValueError(f"{a.path} has {a.num_runs} runs but {b.path} has {b.num_runs}")
    if not np.allclose(a.runs["initial_pose"], b.runs["initial_pose"], atol=1e-9):
        raise ValueError(f"{a.path} and {b.path} start their runs from different poses")


def _figure_compare_trajectories(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = _new_figure(15, 7.5)
    axes = figure.subplots(1, 2, sharex=True, sharey=True)
    runs = _trajectory_runs(sets[0][1])
    for ax, (label, ds, _) in zip(axes, sets, strict=True):
        _plot_trajectories(ax, ds, runs, ranges=True)
        _xy_axes(ax, f"{label}: {_reached_text(ds)}")
    which = "all runs" if len(runs) == sets[0][1].num_runs else f"first {len(runs)} runs"
    figure.suptitle(
        f"Trajectories, {which} ({_describe(sets[0][1])}); dashed: 1.5 m scanner range at the "
        "start; robot outline: start, filled: end",
        fontsize=11,
    )
    return _save(figure, out / "compare_trajectories.png")


def _figure_compare_finals(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = _new_figure(8, 7.5)
    ax = figure.subplots()
    _plot_finals(ax, sets)
    ax.set_title(f"Final positions ({_describe(sets[0][1])})", fontsize=10)
    return _save(figure, out / "compare_final_positions.png")


def _figure_compare_errors(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = _new_figure(12, 8)
    _plot_errors(figure, sets)
    return _save(figure, out / "compare_errors_over_time.png")


def _figure_compare_time(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = _new_figure(8, 5)
    ax = figure.subplots()
    _plot_time_to_goal(ax, sets)
    ax.set_title(
        f"Time to reach the goal ({_describe(sets[0][1])}; misses not counted)", fontsize=10
    )
    return _save(figure, out / "compare_time_to_goal.png")


def _figure_compare_heatmaps(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = _new_figure(15, 7)
    axes = figure.subplots(1, 2, sharex=True, sharey=True)
    datasets = [ds for _, ds, _ in sets]
    edges = _heatmap_edges(datasets)
    norm = _heatmap_norm(datasets, edges)  # one colour scale, so the panels compare
    for ax, (label, ds, _) in zip(axes, sets, strict=True):
        image = _plot_heatmap(ax, ds, edges, norm, f"{label}: {ds.num_steps} control steps")
    figure.colorbar(
        image,
        ax=list(axes),
        label=f"control steps per {HEATMAP_CELL * 100:.0f} cm cell",
        shrink=0.8,
    )
    figure.suptitle(f"Positions heat maps ({_describe(datasets[0])})", fontsize=11)
    return _save(figure, out / "compare_heatmaps.png")


def plot_comparison(
    expert_dir: str | Path,
    learned_dir: str | Path,
    out_dir: str | Path,
    labels: tuple[str, str] = ("expert", "learned"),
) -> list[Path]:
    """Figures of the same run set driven by two policies; return the PNG paths.

    compare_trajectories (two panels; all runs of a demo set, else the first 10), compare_final_
    positions, compare_errors_over_time (bands of both), compare_time_to_goal (overlaid) and
    compare_heatmaps (side by side, one colour scale). Raises ValueError if the two datasets do
    not start the same runs from the same poses.
    """
    a, b = Dataset.open(expert_dir), Dataset.open(learned_dir)
    check_same_runs(a, b)
    sets = [(labels[0], a, _POLICY_COLOURS[0]), (labels[1], b, _POLICY_COLOURS[1])]
    out = Path(out_dir)
    return [
        _figure_compare_trajectories(sets, out),
        _figure_compare_finals(sets, out),
        _figure_compare_errors(sets, out),
        _figure_compare_time(sets, out),
        _figure_compare_heatmaps(sets, out),
    ]
