"""The panels the figures are made of: starts, final positions, heat maps, times, error bands,
trajectories. Each draws on one matplotlib Axes (or Figure) from one or more datasets."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.plots.draw import (
    draw_goal,
    draw_range,
    draw_robot,
    draw_station,
    fit_limits,
    run_colour,
    xy_axes,
)
from marxbot_mj.plots.stats import (
    describe,
    error_bands,
    final_offsets,
    initial_poses,
    longest_run,
    per_run,
    reached_text,
    station,
    station_size,
)
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import pose_errors
from marxbot_mj.world.stations import BOXES

HEATMAP_CELL = 0.02  # m, side of a heat-map cell
LOG_FLOOR = 1e-6  # m or rad: errors below it are drawn at it on log axes
PolicySet = tuple[str, Dataset, Any]  # (label, dataset, colour) of one policy in a figure


def plot_initial(ax: Axes, ds: Dataset) -> None:
    """Initial poses as arrows coloured by time to goal; misses as red crosses."""
    initial = ds.runs["initial_pose"]
    seconds = ds.runs["steps_to_goal"] * C.CONTROL_TIMESTEP
    reached = ds.runs["reached"]
    draw_station(ax, station(ds), size=station_size(ds))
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
    xy_axes(ax, f"Initial poses (arrow: heading; {reached_text(ds)})")
    fit_limits(ax, initial[:, :2])
    ax.legend(loc="upper right", fontsize=8)


def _zoom_half_width(offsets_mm: np.ndarray) -> float:
    """Half-width (mm) of the final-position view: the closest 90 % of runs and at least 3 mm,
    so one far miss does not shrink the cluster at the goal to a dot."""
    extent = np.abs(offsets_mm).max(axis=1)
    return max(3.0, 1.25 * float(np.quantile(extent, 0.9, method="lower")))


def plot_finals(ax: Axes, sets: Sequence[PolicySet]) -> None:
    """Final positions (dots) of one or more datasets in mm from the goal, zoomed on it; runs
    outside the view are drawn on its edge as hollow triangles.

    Each run is placed relative to its own goal (Task 2 goals differ); the station is drawn
    relative to the first run's goal, which is every run's goal in Task 1.
    """
    first = sets[0][1]
    goal = first.runs["goal_pose"][0]
    offsets_mm = [final_offsets(ds) * 1000 for _, ds, _ in sets]
    half = _zoom_half_width(np.concatenate(offsets_mm))
    size = station_size(first)
    draw_station(ax, station(first), alpha=0.8, origin=goal[:2], scale=1000, size=size)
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


def heatmap_edges(datasets: Sequence[Dataset]) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges (m) on a HEATMAP_CELL grid covering every visited position and the station."""
    boxes = BOXES * max((station_size(ds) for ds in datasets), default=1.0)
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


def plot_heatmap(
    ax: Axes, ds: Dataset, edges: tuple[np.ndarray, np.ndarray], norm: LogNorm, title: str
) -> Any:
    counts = _heatmap_counts(ds, edges)
    image = ax.pcolormesh(
        edges[0], edges[1], np.ma.masked_equal(counts, 0).T, cmap="magma_r", norm=norm, zorder=1
    )
    draw_station(ax, station(ds), alpha=0.9, size=station_size(ds))
    goals = ds.runs["goal_pose"]
    if (goals == goals[0]).all():  # one goal (Task 1); Task 2's thousands would hide the map
        draw_goal(ax, goals[0], label=None)
    xy_axes(ax, title)
    ax.set_xlim(edges[0][0], edges[0][-1])
    ax.set_ylim(edges[1][0], edges[1][-1])
    return image


def heatmap_norm(datasets: Sequence[Dataset], edges: tuple[np.ndarray, np.ndarray]) -> LogNorm:
    peak = max(float(_heatmap_counts(ds, edges).max()) for ds in datasets)
    return LogNorm(vmin=1, vmax=max(peak, 2))


def plot_time_to_goal(ax: Axes, sets: Sequence[PolicySet]) -> None:
    """Histogram(s) of the time to first reach the goal, reached runs only (misses in legend)."""
    longest = longest_run([ds for _, ds, _ in sets])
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
            label=f"{label}: {reached_text(ds)}{median}",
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


def plot_errors(figure: Figure, sets: Sequence[PolicySet]) -> None:
    """2 x 2: distance and heading error over time, linear (top) and log (bottom) scale."""
    axes = figure.subplots(2, 2, sharex=True)
    length = longest_run([ds for _, ds, _ in sets])  # both policies on one time axis
    for column, (key, ylabel, tolerance) in enumerate(_ERROR_KEYS):
        for label, ds, colour in sets:
            bands = error_bands(per_run(ds, key), length)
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


def plot_positions_over_time(figure: Figure, ds: Dataset) -> None:
    """x and y (m) over time as bands, finished runs holding their final position."""
    poses = per_run(ds, "robot_pose")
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
        f"Position in world coordinates over time ({describe(ds)}): median, 25–75 %, 10–90 %.\n"
        "Finished runs hold their final position until the longest run ends.",
        fontsize=10,
    )


def plot_trajectories(ax: Axes, ds: Dataset, runs: Sequence[int], *, ranges: bool) -> None:
    """Each run a coloured path; the robot drawn at its start (outline) and end (filled)."""
    poses = per_run(ds, "robot_pose")
    draw_station(ax, station(ds), size=station_size(ds))
    points = [ds.runs["initial_pose"][:, :2]]
    for k, i in enumerate(runs):
        colour = run_colour(k, len(runs))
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
    goals = ds.runs["goal_pose"][list(runs)]
    if (goals == goals[0]).all():
        draw_goal(ax, goals[0], label=None)
    else:  # Task 2: each run's own goal, in its colour
        for k, goal in enumerate(goals):
            draw_goal(ax, goal, label=None, colour=run_colour(k, len(runs)))
        points.append(goals[:, :2])
    fit_limits(ax, np.concatenate(points), margin=0.2)
    if len(runs) <= 10:
        ax.legend(loc="best", fontsize=7, ncols=2)


def trajectory_runs(ds: Dataset, limit: int = 10) -> list[int]:
    """All runs of a demo set; else the first `limit` (the figure stays readable)."""
    n = ds.num_runs if initial_poses(ds).startswith("demo") else min(limit, ds.num_runs)
    return list(range(n))


def plot_error_cdfs(axes: Sequence[Axes], sets: Sequence[PolicySet]) -> None:
    """Fraction of runs whose final position (left) and heading (right) error is within a
    tolerance, against the tolerance; crosses: both within the paired tolerances of
    `closed_loop.TOLERANCES` (strict 1 mm, 0.5° ... docking 2 cm, 5°)."""
    from marxbot_mj.metrics.closed_loop import TOLERANCES

    for label, ds, colour in sets:
        position, heading = pose_errors(ds.runs["final_pose"], ds.runs["goal_pose"])
        for ax, errors, scale in ((axes[0], position, 1000), (axes[1], heading, 180 / np.pi)):
            values = np.sort(np.maximum(errors * scale, 1e-3))
            ax.step(values, np.arange(1, len(values) + 1) / len(values), where="post",
                    color=colour, label=label)  # fmt: skip
        joint = [((position < p) & (heading < h)).mean() for p, h in TOLERANCES]
        axes[0].plot([p * 1000 for p, _ in TOLERANCES], joint, "x", color=colour, markersize=8,
                     label=f"{label}: position and heading (paired tolerances)")  # fmt: skip
    for ax, unit, marks in (
        (axes[0], "mm", [p * 1000 for p, _ in TOLERANCES]),
        (axes[1], "°", [np.degrees(h) for _, h in TOLERANCES]),
    ):
        for mark in (marks[0], marks[-1]):  # strict, docking
            ax.axvline(mark, color="grey", linestyle=":", linewidth=1)
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(f"tolerance ({unit}); dotted: strict and docking")
        ax.grid(True, which="both", linewidth=0.3, alpha=0.5)
        ax.legend(loc="lower right", fontsize=8)
    axes[0].set_ylabel("fraction of runs within the tolerance at the end")
    axes[0].set_title("final position error", fontsize=10)
    axes[1].set_title("final heading error", fontsize=10)
