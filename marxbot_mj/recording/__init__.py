"""Rerun recordings (`.rrd`) of runs; the only package that imports rerun (rerun-sdk 0.41).

Every file is written through its own `rr.RecordingStream` (never the global recording) straight
to disk, with a blueprint that opens on a top view of the world beside the plots.

Entity tree of one file (one subtree per run, NAME e.g. ``run_007``)::

    world                              view coordinates: right-handed, z up (static)
    world/station/<geom>               the three station boxes in their colours (static)
    world/scale_1m                     a 1 m scale bar with its label (static)
    world/NAME/goal                    goal pose: transform + robot outline + heading (static)
    world/NAME/robot                   Transform3D of the robot per step (x, y, yaw)
    world/NAME/robot/body|heading|range    cylinder, heading arrow, 1.5 m scanner range (static)
    world/NAME/robot/scan/{hits,rays}  the scan's hits (points, rays) in the robot frame, per step
    world/NAME/trajectory/<label>      the path so far, world frame, per step
    world/NAME/compare_robot           the compared run's robot (outline), when given
    plots/NAME/wheels/{left,right}/{applied,expert}   wheel speeds (m/s)
    plots/NAME/position_error/<label>, plots/NAME/heading_error/<label>   m and rad

Timelines: ``step`` (control steps) and ``sim_time`` (seconds, step x 0.1 s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.metrics.closed_loop import check_same_runs
from marxbot_mj.recording.layout import blueprint
from marxbot_mj.recording.log import entity_name, log_run, log_world, scan_points

RECORDINGS_DIR = "recordings"
APPLICATION = "marxbot-mj"

__all__ = ["record_runs", "record_dataset", "representative_runs", "entity_name", "scan_points"]


def _policy_label(ds: Dataset) -> str:
    """What drove a dataset's runs (its config's 'policy': 'expert', or a network's name and
    hash, 'maxpool+dropout-poly (3f2a...)'), as an entity name: the name without the hash."""
    policy = str(ds.config.get("policy", "run")).split(" (")[0]
    return entity_name(Path(policy).stem if "/" in policy else policy)


def record_runs(
    path: str | Path,
    runs: list[dict],
    *,
    station: str,
    labels: list[str] | None = None,
    compare: list[dict] | None = None,
    policy_label: str = "run",
    compare_label: str = "expert",
) -> Path:
    """Write the runs into one `.rrd` file and return its path.

    runs: per-step dicts as `Dataset.run(i)` returns them (robot_pose (T, 3), scan_distance
    (T, 180), scan_colour (T, 180, 3), applied_command and expert_command_clamped (T, 2),
    position_error and heading_error (T,), goal_pose (T, 3)). labels: one subtree name per run
    (default run_000, run_001, ...). compare: one run per run (e.g. the expert's from the same
    start) whose robot, trajectory and errors are drawn beside it, labelled `compare_label`.
    """
    if not runs:
        raise ValueError("record_runs needs at least one run")
    names = [f"run_{i:03d}" for i in range(len(runs))] if labels is None else list(labels)
    if len(names) != len(runs) or len({entity_name(n) for n in names}) != len(names):
        raise ValueError(f"need {len(runs)} distinct labels, got {names}")
    names = [entity_name(n) for n in names]
    policy_label, compare_label = entity_name(policy_label), entity_name(compare_label)
    if policy_label == compare_label:
        raise ValueError(f"policy_label and compare_label must differ, both are {policy_label!r}")
    if compare is not None and len(compare) != len(runs):
        raise ValueError(f"compare has {len(compare)} runs, runs has {len(runs)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # One application id per file: the viewer keys blueprints by application, so two files
    # open at once must not share one (each blueprint names its own runs).
    rec = rr.RecordingStream(f"{APPLICATION} {path.stem}")
    rec.set_log_time_enabled(False)  # wall-clock time of logging means nothing here
    rec.save(path, default_blueprint=blueprint(names, runs, compare))
    log_world(rec, station)
    for i, (name, run) in enumerate(zip(names, runs, strict=True)):
        log_run(
            rec,
            name,
            run,
            compare=None if compare is None else compare[i],
            policy_label=policy_label,
            compare_label=compare_label,
        )
    rec.flush()
    rec.disconnect()  # closes the file and writes its footer
    return path


def representative_runs(ds: Dataset, misses: int = 2) -> dict[int, str]:
    """Run index -> why it was picked: the fastest, median and slowest of the runs that reached
    the goal, and the nearest and farthest misses (by final distance), at most `misses`."""
    reached = np.flatnonzero(ds.runs["reached"])
    picks: dict[int, str] = {}
    if len(reached):
        order = reached[np.argsort(ds.runs["steps_to_goal"][reached], kind="stable")]
        for index, why in ((0, "fastest"), (len(order) // 2, "median"), (-1, "slowest")):
            picks.setdefault(int(order[index]), why)
    missed = np.flatnonzero(~ds.runs["reached"])
    if len(missed) and misses > 0:
        offset = ds.runs["final_pose"][missed, :2] - ds.runs["goal_pose"][missed, :2]
        order = missed[np.argsort(np.hypot(offset[:, 0], offset[:, 1]), kind="stable")]
        for index, why in ((0, "nearest_miss"), (-1, "farthest_miss"))[:misses]:
            picks.setdefault(int(order[index]), why)
    return picks


def record_dataset(
    dataset_dir: str | Path,
    runs: list[int] | None = None,
    out_dir: str | Path | None = None,
    *,
    compare_dir: str | Path | None = None,
    labels: tuple[str, str] | None = None,
) -> list[Path]:
    """Write `.rrd` recordings of a dataset's runs; return their paths.

    Into `out_dir`, default `dataset_dir/recordings/`. Demo sets (demo-* starts) by default go
    into one file with every run (`<initial_poses>.rrd`); otherwise one file per run, the
    `representative_runs` by default (`run_007_fastest.rrd`, ...) or the given `runs`.
    `compare_dir`: a dataset of the same starts driven by another policy (e.g. the expert's,
    when `dataset_dir` is a learned controller's evaluation), drawn beside each run; `labels`
    name the two (this dataset's, compare_dir's), by default the policies their configs name.
    """
    ds = Dataset.open(dataset_dir)
    if ds.num_runs == 0:
        raise ValueError(f"{dataset_dir} holds no complete run to record")
    other = None
    if compare_dir is not None:
        other = Dataset.open(compare_dir)
        check_same_runs(ds, other)
    if labels is None:
        labels = (_policy_label(ds), "compare" if other is None else _policy_label(other))
        if labels[0] == labels[1]:
            labels = (labels[0], f"{labels[1]}_compare")
    station = str(ds.config.get("station", "mono"))
    out = Path(out_dir) if out_dir is not None else Path(dataset_dir) / RECORDINGS_DIR
    kind = entity_name(ds.config.get("initial_poses", "uniform"))  # from the file: sanitised

    def record(path: Path, indices: list[int]) -> Path:
        return record_runs(
            path,
            [ds.run(i) for i in indices],
            station=station,
            labels=[f"run_{i:03d}" for i in indices],
            compare=None if other is None else [other.run(i) for i in indices],
            policy_label=labels[0],
            compare_label=labels[1],
        )

    if runs is None and kind.startswith("demo"):
        return [record(out / f"{kind}.rrd", list(range(ds.num_runs)))]
    if runs is None:
        picks = representative_runs(ds)
    else:
        bad = [i for i in runs if not 0 <= i < ds.num_runs]
        if bad:
            raise ValueError(f"runs {bad} are not in 0..{ds.num_runs - 1}")
        picks = {int(i): "" for i in runs}
    return [
        record(out / f"run_{i:03d}{'_' + why if why else ''}.rrd", [i]) for i, why in picks.items()
    ]
