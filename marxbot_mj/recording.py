"""Rerun recordings (`.rrd`) of runs; the only module that imports rerun (rerun-sdk 0.41).

Every file is written through its own `rr.RecordingStream` (never the global recording) straight
to disk, with a blueprint that opens on a top view of the world beside the plots.

Entity tree of one file (one subtree per run, NAME e.g. ``run_007``)::

    world                              view coordinates: right-handed, z up (static)
    world/station/<geom>               the three station boxes in their colours (static)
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

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from marxbot_mj import constants as C
from marxbot_mj.dataset import Dataset
from marxbot_mj.plots import check_same_runs, station_parts

RECORDINGS_DIR = "recordings"
APPLICATION = "marxbot-mj"
_MIN_VIEW = 3.0  # m, smallest extent the top view shows
_TRAJECTORY_Z = 0.004  # m: paths lie just above the floor grid
_POINT_RADIUS = -3.0  # negative: UI points, so scan points stay visible at any zoom
_LINE_RADIUS = -1.5
_COLOURS = {  # RGB 0-255
    "policy": (31, 119, 180),
    "compare": (255, 127, 14),
    "left": (31, 119, 180),
    "left_expert": (150, 190, 230),
    "right": (214, 39, 40),
    "right_expert": (240, 160, 160),
    "robot": (200, 200, 210),
    "range": (190, 190, 190),
    "goal": (230, 180, 0),
}
Run = Mapping[str, np.ndarray]  # per-step arrays of one run, as `Dataset.run(i)` returns them


def entity_name(text: str, limit: int = 32) -> str:
    """A label made safe as one entity-path part: letters, digits, '_', '-', '.' only."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(text)).strip("_")[:limit]
    return name or "run"


def _policy_label(ds: Dataset) -> str:
    """What drove a dataset's runs (its config's 'policy', e.g. 'expert'), as an entity name;
    a checkpoint path is shortened to its file stem."""
    policy = str(ds.config.get("policy", "run"))
    return entity_name(Path(policy).stem if "/" in policy else policy)


# --------------------------------------------------------------------------- geometry


def _circle(radius: float, z: float = 0.0, n: int = 64) -> np.ndarray:
    """(n + 1, 3) closed circle in the xy plane."""
    angle = np.linspace(0.0, 2 * math.pi, n + 1)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.full(n + 1, z)])


def _yaw_quaternions(yaw: np.ndarray) -> np.ndarray:
    """(T, 4) xyzw quaternions of rotations by yaw (T,) about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(yaw)
    return np.column_stack([zeros, zeros, np.sin(yaw / 2), np.cos(yaw / 2)])


def scan_points(
    distance: np.ndarray, colour: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hits of T scans in the robot frame.

    distance (T, 180) m, colour (T, 180, 3) uint8 RGB; ray i at angle -pi + i*2pi/180, CCW from
    behind, index 90 straight ahead. Misses (reading the full range) are left out. Returns
    positions (H, 3) at scanner height, colours (H, 3) uint8 and hits per scan (T,).
    """
    distance = np.asarray(distance, dtype=np.float64)
    angle = -math.pi + np.arange(distance.shape[1]) * (2 * math.pi / distance.shape[1])
    hit = distance < C.SCAN_RANGE - 1e-6
    d = distance[hit]
    a = np.broadcast_to(angle, distance.shape)[hit]
    positions = np.column_stack([d * np.cos(a), d * np.sin(a), np.full(d.shape, C.SCANNER_HEIGHT)])
    colours = np.asarray(colour, dtype=np.uint8)[hit]
    return positions, colours, hit.sum(axis=1)


def _lift(xy: np.ndarray, z: float = _TRAJECTORY_Z) -> np.ndarray:
    """(T, 2) -> (T, 3) at height z."""
    return np.column_stack([xy[:, 0], xy[:, 1], np.full(len(xy), z)])


def _times(steps: int) -> list[rr.TimeColumn]:
    """The `step` and `sim_time` (s) timelines of steps 0 .. steps-1."""
    index = np.arange(steps)
    return [
        rr.TimeColumn("step", sequence=index),
        rr.TimeColumn("sim_time", duration=index * C.CONTROL_TIMESTEP),
    ]


def _rgb255(rgb: Sequence[float]) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * float(v))) for v in rgb)
    return r, g, b


# --------------------------------------------------------------------------- log_* helpers


def log_world(rec: rr.RecordingStream, station: str) -> None:
    """World orientation (z up) and the station boxes, 0.40 m tall, in their colours."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for part in station_parts(station):
        x0, x1, y0, y1 = part.box
        rec.log(
            f"world/station/{part.name}",
            rr.Boxes3D(
                mins=[[x0, y0, 0.0]],
                sizes=[[x1 - x0, y1 - y0, C.STATION_HEIGHT]],
                colors=[_rgb255(part.rgb)],
                fill_mode="solid",
                labels=[part.label],
                show_labels=False,
            ),
            static=True,
        )


def _log_robot_shape(rec: rr.RecordingStream, path: str, *, solid: bool) -> None:
    """The robot body and heading under `path` (static, in the robot's frame)."""
    if solid:
        rec.log(
            f"{path}/body",
            rr.Cylinders3D(
                lengths=[0.12],
                radii=[C.ROBOT_RADIUS],
                centers=[[0.0, 0.0, 0.06]],
                colors=[_COLOURS["robot"]],
                fill_mode="solid",
            ),
            static=True,
        )
    else:  # an outline only: a ghost that does not hide the run it is compared with
        rec.log(
            f"{path}/body",
            rr.LineStrips3D(
                [_circle(C.ROBOT_RADIUS, 0.01)], colors=[_COLOURS["compare"]], radii=[_LINE_RADIUS]
            ),
            static=True,
        )
    rec.log(
        f"{path}/heading",
        rr.Arrows3D(
            origins=[[0.0, 0.0, 0.125]],
            vectors=[[1.3 * C.ROBOT_RADIUS, 0.0, 0.0]],
            colors=[(20, 20, 20) if solid else _COLOURS["compare"]],
            radii=[0.008],
        ),
        static=True,
    )


def log_goal(rec: rr.RecordingStream, name: str, goal: np.ndarray) -> None:
    """The goal pose (static): a gold robot outline with a heading arrow."""
    path = f"world/{name}/goal"
    rec.log(
        path,
        rr.Transform3D(
            translation=[goal[0], goal[1], 0.0], quaternion=_yaw_quaternions(np.array([goal[2]]))[0]
        ),
        static=True,
    )
    rec.log(
        f"{path}/outline",
        rr.LineStrips3D(
            [_circle(C.ROBOT_RADIUS, 0.002)],
            colors=[_COLOURS["goal"]],
            radii=[_LINE_RADIUS],
            labels=["goal"],
            show_labels=False,
        ),
        static=True,
    )
    rec.log(
        f"{path}/heading",
        rr.Arrows3D(
            origins=[[0.0, 0.0, 0.002]],
            vectors=[[1.3 * C.ROBOT_RADIUS, 0.0, 0.0]],
            colors=[_COLOURS["goal"]],
            radii=[0.006],
        ),
        static=True,
    )


def log_robot(rec: rr.RecordingStream, path: str, pose: np.ndarray, *, solid: bool = True) -> None:
    """The robot's pose (T, 3) as one Transform3D per step on `path`, and its shape under it."""
    _log_robot_shape(rec, path, solid=solid)
    rec.send_columns(
        path,
        indexes=_times(len(pose)),
        columns=rr.Transform3D.columns(
            translation=np.column_stack([pose[:, 0], pose[:, 1], np.zeros(len(pose))]),
            quaternion=_yaw_quaternions(pose[:, 2]),
        ),
    )


def log_scan(rec: rr.RecordingStream, path: str, distance: np.ndarray, colour: np.ndarray) -> None:
    """Per step, the scan's hits in the robot frame, in the colour each ray saw: points at the
    hits and thin rays from the scanner to them (the rays stay visible from above where the
    tall station hides points on its faces); misses are left out. Also the 1.5 m range as a
    faint circle (static)."""
    rec.log(
        f"{path}/range",
        rr.LineStrips3D(
            [_circle(C.SCAN_RANGE, C.SCANNER_HEIGHT, 128)], colors=[_COLOURS["range"]], radii=[-0.5]
        ),
        static=True,
    )
    positions, colours, counts = scan_points(distance, colour)
    times = _times(len(distance))
    rec.send_columns(
        f"{path}/scan/hits",
        indexes=times,
        columns=rr.Points3D.columns(
            positions=positions, colors=colours, radii=np.full(len(positions), _POINT_RADIUS)
        ).partition(counts),
    )
    origin = np.array([0.0, 0.0, C.SCANNER_HEIGHT])
    rays = [np.stack([origin, p]) for p in positions]
    rec.send_columns(
        f"{path}/scan/rays",
        indexes=times,
        columns=rr.LineStrips3D.columns(
            strips=rays, colors=colours, radii=np.full(len(rays), -0.5)
        ).partition(counts),
    )


def log_trajectory(
    rec: rr.RecordingStream, path: str, xy: np.ndarray, colour: Sequence[int]
) -> None:
    """The path so far, (T, 2) world frame: at step k the strip through positions 0..k."""
    rec.log(path, rr.LineStrips3D.from_fields(colors=[colour], radii=[_LINE_RADIUS]), static=True)
    points = _lift(xy)
    for k in range(len(points)):
        # Logged per step because each row is a different strip; T <= 200 keeps this cheap.
        rec.set_time("step", sequence=k)
        rec.set_time("sim_time", duration=k * C.CONTROL_TIMESTEP)
        rec.log(path, rr.LineStrips3D.from_fields(strips=[points[: k + 1]]))
    rec.reset_time()


def log_series(
    rec: rr.RecordingStream, path: str, values: np.ndarray, *, name: str, colour: Sequence[int]
) -> None:
    """One time series (T,) on `path`, styled once (static)."""
    rec.log(path, rr.SeriesLines(colors=[colour], names=[name], widths=[1.5]), static=True)
    rec.send_columns(
        path,
        indexes=_times(len(values)),
        columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)),
    )


def log_commands(rec: rr.RecordingStream, name: str, run: Run) -> None:
    """Wheel speeds (m/s): what was applied and what the expert asked for (clamped)."""
    applied = np.asarray(run["applied_command"], np.float64)
    expert = np.asarray(run["expert_command_clamped"], np.float64)
    for column, side in enumerate(("left", "right")):
        base = f"plots/{name}/wheels/{side}"
        log_series(
            rec,
            f"{base}/applied",
            applied[:, column],
            name=f"{side} applied",
            colour=_COLOURS[side],
        )
        log_series(
            rec,
            f"{base}/expert",
            expert[:, column],
            name=f"{side} expert",
            colour=_COLOURS[f"{side}_expert"],
        )


def log_errors(
    rec: rr.RecordingStream, name: str, run: Run, *, label: str, colour: Sequence[int]
) -> None:
    """Position error (m) and heading error (rad) of one run over time."""
    for key, unit in (("position_error", "m"), ("heading_error", "rad")):
        log_series(
            rec, f"plots/{name}/{key}/{label}", run[key], name=f"{label} ({unit})", colour=colour
        )


def log_run(
    rec: rr.RecordingStream,
    name: str,
    run: Run,
    *,
    compare: Run | None = None,
    policy_label: str = "run",
    compare_label: str = "expert",
) -> None:
    """Everything of one run under world/NAME and plots/NAME (see the module docstring)."""
    _check_run(run, name)
    pose = np.asarray(run["robot_pose"], np.float64)
    log_goal(rec, name, np.asarray(run["goal_pose"])[0])
    log_robot(rec, f"world/{name}/robot", pose)
    log_scan(rec, f"world/{name}/robot", run["scan_distance"], run["scan_colour"])
    log_trajectory(rec, f"world/{name}/trajectory/{policy_label}", pose[:, :2], _COLOURS["policy"])
    log_commands(rec, name, run)
    log_errors(rec, name, run, label=policy_label, colour=_COLOURS["policy"])
    if compare is not None:
        _check_run(compare, f"{name} (compare)")
        other = np.asarray(compare["robot_pose"], np.float64)
        log_robot(rec, f"world/{name}/compare_robot", other, solid=False)
        log_trajectory(
            rec, f"world/{name}/trajectory/{compare_label}", other[:, :2], _COLOURS["compare"]
        )
        log_errors(rec, name, compare, label=compare_label, colour=_COLOURS["compare"])


_RUN_KEYS = (
    "robot_pose",
    "goal_pose",
    "scan_distance",
    "scan_colour",
    "applied_command",
    "expert_command_clamped",
    "position_error",
    "heading_error",
)


def _check_run(run: Run, name: str) -> None:
    missing = [k for k in _RUN_KEYS if k not in run]
    if missing:
        raise ValueError(f"run {name} lacks {missing} (pass the dict that Dataset.run returns)")
    steps = len(run["robot_pose"])
    if steps == 0:
        raise ValueError(f"run {name} has no steps")
    wrong = [k for k in _RUN_KEYS if len(run[k]) != steps]
    if wrong:
        raise ValueError(f"run {name}: {wrong} do not have {steps} rows like robot_pose")


# --------------------------------------------------------------------------- blueprint


def _top_view(runs: Sequence[Run], compare: Sequence[Run] | None) -> rrb.Spatial3DView:
    """A 3-D view looking straight down, x to the right and y up (not mirrored)."""
    xy = [np.asarray(r["robot_pose"])[:, :2] for r in [*runs, *(compare or [])]]
    boxes = np.array(C.STATION_BOXES)
    xy.append(np.column_stack([boxes[:, :2].ravel(), boxes[:, 2:].ravel()]))
    xy = np.concatenate(xy)
    lo, hi = xy.min(axis=0) - 0.3, xy.max(axis=0) + 0.3
    centre = (lo + hi) / 2
    # Straight down, with the camera's up along +y: x right, y up. (An up of +z with the eye
    # nudged off the vertical came out rotated by 180 degrees in the 0.41 viewer.) The height
    # fits the extent into the default field of view (about 50 degrees vertically) of a view
    # about 1.4 times wider than tall, tuned by screenshot.
    # At least 3 m across: closer, the 0.40 m tall station looks distorted by perspective.
    width, depth = hi - lo
    height = 1.1 * float(max(depth, width / 1.4, _MIN_VIEW))
    eye = rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=[centre[0], centre[1], height],
        look_target=[centre[0], centre[1], 0.0],
        eye_up=[0.0, 1.0, 0.0],
    )
    return rrb.Spatial3DView(
        origin="/world",
        name="top view (x right, y up)",
        eye_controls=eye,
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.5),
    )


def _plots(name: str) -> rrb.Vertical:
    """Wheel speeds, distance and heading error of one run; legends where the curves have
    settled (top right: speeds and errors go to zero at the goal)."""
    views = [
        ("wheels", "wheel speeds (m/s)"),
        ("position_error", "distance to goal (m)"),
        ("heading_error", "heading error (rad)"),
    ]
    return rrb.Vertical(
        *(
            rrb.TimeSeriesView(
                origin=f"/plots/{name}/{key}",
                name=f"{name}: {title}",
                plot_legend=rrb.PlotLegend(corner="RightTop"),
            )
            for key, title in views
        ),
        name=name,
    )


def blueprint(
    names: Sequence[str], runs: Sequence[Run], compare: Sequence[Run] | None
) -> rrb.Blueprint:
    """Top view on the left, the plots of each run on the right (tabs for several runs)."""
    plots = _plots(names[0]) if len(names) == 1 else rrb.Tabs(*(_plots(n) for n in names))
    return rrb.Blueprint(
        rrb.Horizontal(_top_view(runs, compare), plots, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
    )


# --------------------------------------------------------------------------- public API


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
    kind = str(ds.config.get("initial_poses", "uniform"))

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
