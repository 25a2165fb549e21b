"""Why Task 2 is hard on the monochrome station: where one range scan cannot tell the station's
back from its sides.

    python tools/scan_ambiguity.py --data ring=logs/ambiguity/data-t2-poly \\
        --data fixed=logs/scale/data-poly-8000 --json docs/results/task2-mono/scan_ambiguity.json

The station's outline is a 40 x 40 cm square (`world.stations.BOXES`: x -0.17 .. 0.23 m, y -0.2
.. 0.2 m) whose back and two sides are flat 40 cm walls; only the front, the opening, differs. So
a robot whose pose is turned by 90, 180 or 270 degrees about the square's centre may see the same
ranges. For each state of an expert dataset (its recorded robot poses; the dataset's station
does not matter, the shape is the same), the tool casts the scan from the pose and from its three
turned twins on each station and counts a state as a twin where every ray's range agrees within
`--tolerance` (and, on the polychrome station, every ray's colour too). At a twin state a
monochrome scan holds no clue which of the twins is true, so a learner that must reach a goal
fixed in the station's frame (Task 2) cannot know where it lies; the tool also gives how far
apart the goal is, in the robot's frame, between the true pose and its twins, and which share
of the runs' goals are themselves twin poses (where a run must end).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BANDS = ((0.0, 0.6), (0.6, 1.2), (1.2, 9.9))  # m from the square's centre
SECTORS = {"front": (0, 45), "side": (45, 135), "back": (135, 181)}  # |bearing| from the axis
MEMORY_RUNS = 300  # whole runs looked at for what an earlier scan could tell


def square_centre() -> np.ndarray:
    from marxbot_mj.world.stations import BOXES

    return np.array([(BOXES[:, 0].min() + BOXES[:, 1].max()) / 2,
                     (BOXES[:, 2].min() + BOXES[:, 3].max()) / 2])  # fmt: skip


def turned(poses: np.ndarray, quarter: int, centre: np.ndarray) -> np.ndarray:
    """(N, 3) the poses turned by quarter * 90 degrees about `centre` (station frame)."""
    a = quarter * np.pi / 2
    c, s = np.cos(a), np.sin(a)
    xy = poses[:, :2] - centre
    out = np.empty_like(poses)
    out[:, 0] = centre[0] + c * xy[:, 0] - s * xy[:, 1]
    out[:, 1] = centre[1] + s * xy[:, 0] + c * xy[:, 1]
    out[:, 2] = np.angle(np.exp(1j * (poses[:, 2] + a)))
    return out


def _goal_in_robot_frame(poses: np.ndarray, goal: np.ndarray) -> np.ndarray:
    d = goal[:, :2] - poses[:, :2]
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def twins(poses: np.ndarray, station: str, tolerance: float) -> np.ndarray:
    """(N, 3) bool: the scan from each pose equals the one from its turn by 1, 2, 3 quarters
    (ranges within `tolerance` m on every ray; colours equal too on a station with colours)."""
    from marxbot_mj.world.scanner import Scanner
    from marxbot_mj.world.scene import build_model, build_static_model, resting_height

    scanner = Scanner(build_static_model(station))
    heights = np.full(len(poses), resting_height(build_model(station, rangefinders=False)))
    distance, colour = scanner.scan(poses, heights)
    centre, out = square_centre(), np.zeros((len(poses), 3), bool)
    for q in (1, 2, 3):
        d, c = scanner.scan(turned(poses, q, centre), heights)
        same = np.all(np.abs(d - distance) <= tolerance, axis=1)
        out[:, q - 1] = same & np.all(c == colour, axis=(1, 2))
    return out


def _share(mask: np.ndarray, where: np.ndarray) -> dict:
    return {
        "states": int(where.sum()),
        "twin_fraction": float(mask[where].mean()) if where.any() else None,
    }


def memory(data, tolerance: float, runs: int) -> dict:
    """Whether a memory could tell the twins apart on the monochrome station: over the first
    `runs` runs, every step, the twin states whose run showed a telling scan (one that sees the
    station and has no twin) at an earlier step, and the runs that end at a twin pose."""
    from marxbot_mj.world import constants as C

    twin_after, twins_all, end_twin, end_told = 0, 0, 0, 0
    for run in range(min(runs, data.num_runs)):
        steps = data.run(run, ["robot_pose", "scan_distance"])
        seen = np.any(steps["scan_distance"] < C.SCAN_RANGE, axis=1)
        twin = twins(steps["robot_pose"], "mono", tolerance).any(axis=1) & seen
        telling = seen & ~twin
        told_before = np.concatenate([[False], np.cumsum(telling)[:-1] > 0])
        twins_all += int(twin.sum())
        twin_after += int((twin & told_before).sum())
        if twin[-1]:
            end_twin += 1
            end_told += int(told_before[-1])
    return {"runs": min(runs, data.num_runs), "twin_states": twins_all,
            "twin_states_after_a_telling_scan": twin_after / max(twins_all, 1),
            "runs_ending_at_a_twin": end_twin,
            "of_them_after_a_telling_scan": end_told / max(end_twin, 1)}  # fmt: skip


def measure(path: Path, states: int, seed: int, tolerance: float, plot: list | None = None) -> dict:
    """The dataset's twin shares per station; `plot` (a list) receives (poses, twin) of mono."""
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.world import constants as C

    data = Dataset.open(path, verify=False)
    steps = data.steps(None, ["robot_pose", "goal_pose", "scan_distance"])
    rng = np.random.default_rng(seed)
    pick = np.sort(
        rng.choice(len(steps["robot_pose"]), min(states, len(steps["robot_pose"])), False)
    )
    pose, goal = steps["robot_pose"][pick], steps["goal_pose"][pick]
    seen = np.any(steps["scan_distance"][pick] < C.SCAN_RANGE, axis=1)
    rel = pose[:, :2] - square_centre()
    radius = np.hypot(rel[:, 0], rel[:, 1])
    bearing = np.degrees(np.abs(np.arctan2(rel[:, 1], rel[:, 0])))  # 0: facing the opening
    result = {"dataset": str(path), "task": data.config["task"], "states": int(len(pick)),
              "sees_station_fraction": float(seen.mean()), "stations": {}}  # fmt: skip
    true_goal = _goal_in_robot_frame(pose, goal)
    for station in ("mono", "poly"):
        twin = twins(pose, station, tolerance)
        any_twin = twin.any(axis=1) & seen
        if plot is not None and station == "mono":
            plot.append((pose, any_twin, seen))
        entry = {"twin_fraction": float(any_twin.mean()),
                 "twin_fraction_by_turn": {f"{90 * q} deg": float((twin[:, q - 1] & seen).mean())
                                           for q in (1, 2, 3)},
                 "by_distance": {f"{lo}-{hi} m": _share(any_twin, (radius >= lo) & (radius < hi))
                                 for lo, hi in BANDS},
                 "by_sector": {name: _share(any_twin, (bearing >= lo) & (bearing < hi))
                               for name, (lo, hi) in SECTORS.items()}}  # fmt: skip
        if any_twin.any():  # how far the twins are, and how many rays they see
            hits = np.sum(steps["scan_distance"][pick][any_twin] < C.SCAN_RANGE, axis=1)
            entry["twin_radius_min_m"] = float(radius[any_twin].min())
            entry["twin_hit_rays_max"] = int(hits.max())
            # where the goal would be, in the robot frame, had a twin been true
            gaps = []
            for q in (1, 2, 3):
                other = _goal_in_robot_frame(turned(pose, q, square_centre()), goal)
                gaps.append(np.linalg.norm(other - true_goal, axis=1)[twin[:, q - 1] & seen])
            gaps = np.concatenate(gaps)
            entry["goal_gap_median_m"] = float(np.median(gaps))
        goals = np.asarray(data.runs["goal_pose"])  # a robot standing at its run's goal
        entry["goal_twin_fraction"] = float(twins(goals, station, tolerance).any(axis=1).mean())
        result["stations"][station] = entry
    result["stations"]["mono"]["memory"] = memory(data, tolerance, MEMORY_RUNS)
    return result


def figure(name: str, pose: np.ndarray, twin: np.ndarray, seen: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from marxbot_mj.world.stations import BOXES

    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    for mask, colour, label in ((seen & ~twin, "0.6", "the scan tells the pose"),
                                (twin, "tab:red", "a turned pose gives the same ranges"),
                                (~seen, "tab:blue", "the scan shows nothing")):  # fmt: skip
        ax.scatter(pose[mask, 0], pose[mask, 1], s=2, color=colour, label=f"{label} "
                   f"({100 * mask.mean():.0f} %)")  # fmt: skip
    for x0, x1, y0, y1 in BOXES:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="k"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), station frame (the opening faces +x)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"monochrome station, the {name} expert's states")
    ax.legend(loc="upper right", markerscale=4, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", action="append", required=True, help="NAME=DATASET")
    parser.add_argument("--states", type=int, default=20000, help="states sampled per dataset")
    parser.add_argument("--seed", type=int, default=0, help="which states are sampled")
    parser.add_argument("--tolerance", type=float, default=0.001, help="m, per ray")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from marxbot_mj.data.provenance import provenance

    record = {**provenance(),
              "command": " ".join(["python tools/scan_ambiguity.py", *sys.argv[1:]]),
              "tolerance_m": args.tolerance, "datasets": {}}  # fmt: skip
    for item in args.data:
        name, _, path = item.partition("=")
        plot: list = []
        record["datasets"][name] = measure(Path(path), args.states, args.seed, args.tolerance, plot)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            figure(name, *plot[0], args.json.with_name(f"{args.json.stem}-{name}.png"))
    from marxbot_mj.data.output import publish_record

    publish_record(record, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
