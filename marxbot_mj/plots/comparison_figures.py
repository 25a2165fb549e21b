"""Figures of the same run set driven by two policies (the expert and a learned controller)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.metrics.closed_loop import check_same_runs
from marxbot_mj.plots.draw import new_figure, save, xy_axes
from marxbot_mj.plots.panels import (
    HEATMAP_CELL,
    PolicySet,
    heatmap_edges,
    heatmap_norm,
    plot_error_cdfs,
    plot_errors,
    plot_finals,
    plot_heatmap,
    plot_time_to_goal,
    plot_trajectories,
    trajectory_runs,
)
from marxbot_mj.plots.stats import describe, reached_text

_POLICY_COLOURS = ("tab:blue", "tab:orange")


def _figure_compare_trajectories(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(15, 7.5)
    axes = figure.subplots(1, 2, sharex=True, sharey=True)
    runs = trajectory_runs(sets[0][1])
    for ax, (label, ds, _) in zip(axes, sets, strict=True):
        plot_trajectories(ax, ds, runs, ranges=True)
        xy_axes(ax, f"{label}: {reached_text(ds)}")
    which = "all runs" if len(runs) == sets[0][1].num_runs else f"first {len(runs)} runs"
    figure.suptitle(
        f"Trajectories, {which} ({describe(sets[0][1])}); dashed: 1.5 m scanner range at the "
        "start; robot outline: start, filled: end",
        fontsize=11,
    )
    return save(figure, out / "compare_trajectories.png")


def _figure_compare_finals(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(8, 7.5)
    ax = figure.subplots()
    plot_finals(ax, sets)
    ax.set_title(f"Final positions ({describe(sets[0][1])})", fontsize=10)
    return save(figure, out / "compare_final_positions.png")


def _figure_compare_errors(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(12, 8)
    plot_errors(figure, sets)
    return save(figure, out / "compare_errors_over_time.png")


def _figure_compare_tolerances(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(13, 5.5)
    plot_error_cdfs(figure.subplots(1, 2, sharey=True), sets)
    figure.suptitle(f"Success against the tolerance ({describe(sets[0][1])})", fontsize=11)
    return save(figure, out / "compare_tolerances.png")


def _figure_compare_time(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(8, 5)
    ax = figure.subplots()
    plot_time_to_goal(ax, sets)
    ax.set_title(
        f"Time to reach the goal ({describe(sets[0][1])}; misses not counted)", fontsize=10
    )
    return save(figure, out / "compare_time_to_goal.png")


def _figure_compare_heatmaps(sets: Sequence[PolicySet], out: Path) -> Path:
    figure = new_figure(15, 7)
    axes = figure.subplots(1, 2, sharex=True, sharey=True)
    datasets = [ds for _, ds, _ in sets]
    edges = heatmap_edges(datasets)
    norm = heatmap_norm(datasets, edges)  # one colour scale, so the panels compare
    for ax, (label, ds, _) in zip(axes, sets, strict=True):
        image = plot_heatmap(ax, ds, edges, norm, f"{label}: {ds.num_steps} control steps")
    figure.colorbar(
        image,
        ax=list(axes),
        label=f"control steps per {HEATMAP_CELL * 100:.0f} cm cell",
        shrink=0.8,
    )
    figure.suptitle(f"Positions heat maps ({describe(datasets[0])})", fontsize=11)
    return save(figure, out / "compare_heatmaps.png")


def plot_comparison(
    expert_dir: str | Path,
    learned_dir: str | Path,
    out_dir: str | Path,
    labels: tuple[str, str] = ("expert", "learned"),
) -> list[Path]:
    """Figures of the same run set driven by two policies; return the PNG paths.

    compare_trajectories (two panels; all runs of a demo set, else the first 10), compare_final_
    positions, compare_errors_over_time (bands of both), compare_time_to_goal (overlaid),
    compare_tolerances (success against the tolerance, position and heading) and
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
        _figure_compare_tolerances(sets, out),
        _figure_compare_heatmaps(sets, out),
    ]
