"""Figures of docs/EXPERT.md: `python tools/expert_figures.py [OUT_DIR]` (docs/figures).

* expert_near_goal_labels.png: omega and v a fresh 'clearance' / 'smooth' expert commands round
  the Task 1 goal (goal frame, heading error 0 and 5 deg);
* expert_near_goal_paths.png: physics paths from off-path starts within 3 cm of the goal;
* expert_ring_paths.png: physics paths of the 'smooth' expert to the ring goals it takes
  longest to reach (beside and behind the station), with the waypoints;
* expert_search_paths.png: blank-scan Task 1 starts: the search arc, the turn on the spot, and
  the scan's 1.5 m reach round the station.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from expert_eval import drive, label_grid  # noqa: E402  (tools/, beside this script)
from matplotlib.patches import Rectangle  # noqa: E402

from marxbot_mj.episode.rules import expert_config  # noqa: E402
from marxbot_mj.episode.runs import draw_runs  # noqa: E402
from marxbot_mj.expert.law import Expert  # noqa: E402
from marxbot_mj.expert.planner import waypoints  # noqa: E402
from marxbot_mj.expert.smooth import SEARCH, TURN  # noqa: E402
from marxbot_mj.expert.unicycle import TASK1_GOAL  # noqa: E402
from marxbot_mj.world import constants as C  # noqa: E402
from marxbot_mj.world.stations import BOXES, station_distance  # noqa: E402


def _station(ax, colour: str = "0.3") -> None:
    for x0, x1, y0, y1 in BOXES:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=colour))
    ax.set_aspect("equal")


def near_goal_labels(out: Path) -> Path:
    fig, axes = plt.subplots(2, 4, figsize=(16, 7.6), constrained_layout=True)
    for row, name in enumerate(("clearance", "smooth")):
        for col, degrees in enumerate((0.0, 5.0)):
            poses, shape = label_grid(0.05, 0.05, 0.0005, degrees, 1.0)
            poses = poses.reshape(*shape, 3)[..., -1, :].reshape(-1, 3)  # heading error +degrees
            expert = Expert(expert_config(name, "fixed_goal"))
            expert.reset(len(poses))
            _, wheels = expert(poses, TASK1_GOAL)
            n = shape[0]
            v = wheels.mean(axis=1).reshape(n, n).T
            omega = ((wheels[:, 1] - wheels[:, 0]) / C.AXLE).reshape(n, n).T
            extent = (-5, 5, -5, 5)
            for k, (field, lim, unit) in enumerate(((omega, 4.0, "rad/s"), (v, 0.1, "m/s"))):
                ax = axes[row, 2 * col + k]
                im = ax.imshow(
                    field, origin="lower", extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim
                )
                fig.colorbar(im, ax=ax, label=f"{'omega' if k == 0 else 'v'} ({unit})")
                ax.set_title(f"{name}: {'omega' if k == 0 else 'v'}, heading error {degrees:g} deg")
                ax.set_xlabel("x past the goal (cm)")
                ax.set_ylabel("y (cm)")
    fig.suptitle("Task 1 labels round the goal (fresh expert per pose; goal at the centre)")
    return _save(fig, out / "expert_near_goal_labels.png")


def near_goal_paths(out: Path) -> Path:
    rng = np.random.default_rng(0)
    n = 24
    x, y = rng.uniform(-0.03, 0.03, (2, n))
    th = np.radians(rng.uniform(-10, 10, n))
    g = TASK1_GOAL
    starts = np.column_stack([g[0] - x, g[1] - y, g[2] + th])  # goal heading pi: x -> -x
    res = drive(Expert(expert_config("smooth", "fixed_goal")), starts, g)
    fig, ax = plt.subplots(figsize=(8, 6.5), constrained_layout=True)
    for i in range(n):
        p = res["pose"][i][res["live"][i]]
        ax.plot((g[0] - p[:, 0]) * 100, (g[1] - p[:, 1]) * 100, lw=0.8)
        ax.plot((g[0] - p[0, 0]) * 100, (g[1] - p[0, 1]) * 100, "k.", ms=4)
    ax.add_patch(plt.Circle((0, 0), 0.1, fill=False, color="r", lw=1))
    ax.set_xlabel("x past the goal (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_aspect("equal")
    ax.set_title(f"smooth expert in physics from {n} starts within 3 cm / 10 deg (red: 1 mm)")
    return _save(fig, out / "expert_near_goal_paths.png")


def ring_paths(out: Path, runs: int = 400) -> Path:
    initial, goals = draw_runs("ring_goal", "uniform", 0, runs)
    cfg = expert_config("smooth", "ring_goal")
    res = drive(Expert(cfg), initial, goals)
    steps = np.where(res["reached"], res["steps"], 10**6)
    hardest = np.argsort(-steps)[:8]
    fig, ax = plt.subplots(figsize=(10, 9), constrained_layout=True)
    _station(ax)
    w = waypoints(cfg.planner)
    ax.plot(w[::4, 0], w[::4, 1], "o", mfc="none", color="0.5", ms=6, label="waypoints")
    for i in hardest:
        p = res["pose"][i][res["live"][i]]
        (line,) = ax.plot(p[:, 0], p[:, 1], lw=1.2, label=f"run {i}: {res['steps'][i]} steps")
        ax.plot(*p[0, :2], "o", color=line.get_color(), ms=4)
        gx, gy, gyaw = goals[i]
        ax.arrow(
            gx, gy, 0.08 * np.cos(gyaw), 0.08 * np.sin(gyaw), color=line.get_color(), width=0.008
        )
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"Task 2, smooth expert in physics: the 8 slowest of {runs} ring goals (arrow: goal)"
    )
    return _save(fig, out / "expert_ring_paths.png")


def search_paths(out: Path, runs: int = 600) -> Path:
    initial, goals = draw_runs("fixed_goal", "uniform", 0, runs)
    blank = station_distance(initial[:, :2]) > C.SCAN_RANGE + 0.05
    chosen = np.flatnonzero(blank)[:12]
    res = drive(
        Expert(expert_config("smooth", "fixed_goal")), initial[chosen], goals[chosen], scan=True
    )
    fig, ax = plt.subplots(figsize=(10, 8), constrained_layout=True)
    _station(ax)
    xs = np.linspace(-2.2, 2.6, 400)
    gx, gy = np.meshgrid(xs, xs)
    d = station_distance(np.stack([gx, gy], axis=-1))
    ax.contour(gx, gy, d, levels=[C.SCAN_RANGE], colors="0.5", linestyles="--")
    for i in range(len(chosen)):
        live = res["live"][i]
        p, mode = res["pose"][i][live], res["mode"][i][live]
        (line,) = ax.plot(p[:, 0], p[:, 1], lw=0.8)
        searching = np.isin(mode, [SEARCH, TURN])
        ax.plot(p[searching, 0], p[searching, 1], lw=3, alpha=0.5, color=line.get_color())
        ax.plot(*p[0, :2], "o", color=line.get_color(), ms=4)
    ax.set_xlim(-2.2, 2.6)
    ax.set_ylim(-2.0, 2.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Blank-scan Task 1 starts in physics: thick while searching; dashed: 1.5 m reach")
    return _save(fig, out / "expert_search_paths.png")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    out = Path((argv if argv is not None else sys.argv[1:] or ["docs/figures"])[0])
    out.mkdir(parents=True, exist_ok=True)
    for make in (near_goal_labels, near_goal_paths, ring_paths, search_paths):
        print(make(out))


if __name__ == "__main__":
    main()
