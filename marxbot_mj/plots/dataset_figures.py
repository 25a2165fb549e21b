"""The data-generation figures of one dataset (expert or learned closed loop)."""

from __future__ import annotations

from pathlib import Path

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.plots.draw import new_figure, save, xy_axes, xy_figure_height
from marxbot_mj.plots.panels import (
    HEATMAP_CELL,
    heatmap_edges,
    heatmap_norm,
    plot_errors,
    plot_finals,
    plot_heatmap,
    plot_initial,
    plot_positions_over_time,
    plot_time_to_goal,
    plot_trajectories,
)
from marxbot_mj.plots.stats import describe, initial_poses, reached_text

FIGURES_DIR = "figures"


def _figure_initial_final(ds: Dataset, out: Path) -> Path:
    figure = new_figure(13, 6)
    left, right = figure.subplots(1, 2, width_ratios=(1.25, 1))
    plot_initial(left, ds)
    plot_finals(right, [("final", ds, "tab:blue")])
    right.set_title("Final positions (zoomed on the goal)", fontsize=10)
    figure.suptitle(f"Initial and final positions ({describe(ds)})", fontsize=11)
    return save(figure, out / "initial_final_positions.png")


def _figure_heatmap(ds: Dataset, out: Path) -> Path:
    figure = new_figure(8, 7)
    ax = figure.subplots()
    edges = heatmap_edges([ds])
    title = f"Positions heat map: all {ds.num_steps} control steps of {describe(ds)}"
    image = plot_heatmap(ax, ds, edges, heatmap_norm([ds], edges), title)
    figure.colorbar(
        image, ax=ax, label=f"control steps per {HEATMAP_CELL * 100:.0f} cm cell", shrink=0.8
    )
    return save(figure, out / "position_heatmap.png")


def _figure_time_to_goal(ds: Dataset, out: Path) -> Path:
    figure = new_figure(8, 5)
    ax = figure.subplots()
    plot_time_to_goal(ax, [("runs", ds, "tab:blue")])
    ax.set_title(f"Time to reach the goal ({describe(ds)}; misses not counted)", fontsize=10)
    return save(figure, out / "time_to_goal.png")


def _figure_errors(ds: Dataset, out: Path) -> Path:
    figure = new_figure(12, 8)
    plot_errors(figure, [("runs", ds, "tab:blue")])
    return save(figure, out / "errors_over_time.png")


def _figure_positions(ds: Dataset, out: Path) -> Path:
    figure = new_figure(10, 7)
    plot_positions_over_time(figure, ds)
    return save(figure, out / "position_over_time.png")


def _figure_demo(ds: Dataset, out: Path) -> Path:
    xy = ds.steps(keys=["robot_pose"])["robot_pose"][:, :2]
    figure = new_figure(9, xy_figure_height(xy, 8, 0.2))
    ax = figure.subplots()
    plot_trajectories(ax, ds, list(range(ds.num_runs)), ranges=False)
    xy_axes(
        ax,
        f"Trajectories from the {initial_poses(ds)} starts ({describe(ds)}; "
        f"{reached_text(ds)})\nrobot outline: start, filled: end; tick: heading",
    )
    return save(figure, out / "demo_trajectories.png")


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
    if initial_poses(ds).startswith("demo"):
        paths.append(_figure_demo(ds, out))
    return paths
