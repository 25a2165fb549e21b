"""One `log_*` function per kind of thing in a recording: world, robot, goal, scan, paths, plots.

Entity paths are those of the package docstring (`marxbot_mj.recording`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr

from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import HEIGHT as STATION_HEIGHT
from marxbot_mj.world.stations import station_parts

_TRAJECTORY_Z = 0.004  # m: paths lie just above the floor grid
_POINT_RADIUS = -3.0  # negative: UI points, so scan points stay visible at any zoom
LINE_RADIUS = -1.5
COLOURS = {  # RGB 0-255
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
    """A label made safe as one entity-path part, and as a file name: letters, digits, '_', '-'
    and '.' only, never starting with '.' (so never '..'), at most `limit` characters."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(text)).strip("_.")[:limit]
    return name or "run"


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


def log_world(rec: rr.RecordingStream, station: str) -> None:
    """World orientation (z up) and the station boxes, 0.40 m tall, in their colours."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for part in station_parts(station):
        x0, x1, y0, y1 = part.box
        rec.log(
            f"world/station/{part.name}",
            rr.Boxes3D(
                mins=[[x0, y0, 0.0]],
                sizes=[[x1 - x0, y1 - y0, STATION_HEIGHT]],
                colors=[_rgb255(part.rgb)],
                fill_mode="solid",
                labels=[part.label],
                show_labels=False,
            ),
            static=True,
        )
    log_scale_bar(rec)


SCALE_BAR = ((-0.5, -0.5), 1.0)  # m: start (x, y) and length, below the station in a top view


def log_scale_bar(rec: rr.RecordingStream) -> None:
    """A 1 m bar with end ticks and a label, so distances can be read off the top view."""
    (x, y), length = SCALE_BAR
    z, tick = _TRAJECTORY_Z, 0.04
    strips = [
        [[x, y, z], [x + length, y, z]],
        [[x, y - tick, z], [x, y + tick, z]],
        [[x + length, y - tick, z], [x + length, y + tick, z]],
    ]
    rec.log(
        "world/scale_1m",
        rr.LineStrips3D(strips, colors=[(40, 40, 40)] * 3, radii=[LINE_RADIUS] * 3),
        static=True,
    )
    rec.log(
        "world/scale_1m/label",
        rr.Points3D([[x + length / 2, y - 0.08, z]], radii=[0.0], labels=["1 m"],
                    show_labels=True),
        static=True,
    )  # fmt: skip


def _log_robot_shape(rec: rr.RecordingStream, path: str, *, solid: bool) -> None:
    """The robot body and heading under `path` (static, in the robot's frame)."""
    if solid:
        rec.log(
            f"{path}/body",
            rr.Cylinders3D(
                lengths=[0.12],
                radii=[C.ROBOT_RADIUS],
                centers=[[0.0, 0.0, 0.06]],
                colors=[COLOURS["robot"]],
                fill_mode="solid",
            ),
            static=True,
        )
    else:  # an outline only: a ghost that does not hide the run it is compared with
        rec.log(
            f"{path}/body",
            rr.LineStrips3D(
                [_circle(C.ROBOT_RADIUS, 0.01)], colors=[COLOURS["compare"]], radii=[LINE_RADIUS]
            ),
            static=True,
        )
    rec.log(
        f"{path}/heading",
        rr.Arrows3D(
            origins=[[0.0, 0.0, 0.125]],
            vectors=[[1.3 * C.ROBOT_RADIUS, 0.0, 0.0]],
            colors=[(20, 20, 20) if solid else COLOURS["compare"]],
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
            colors=[COLOURS["goal"]],
            radii=[LINE_RADIUS],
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
            colors=[COLOURS["goal"]],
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
            [_circle(C.SCAN_RANGE, C.SCANNER_HEIGHT, 128)], colors=[COLOURS["range"]], radii=[-0.5]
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
    rec.log(path, rr.LineStrips3D.from_fields(colors=[colour], radii=[LINE_RADIUS]), static=True)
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
            colour=COLOURS[side],
        )
        log_series(
            rec,
            f"{base}/expert",
            expert[:, column],
            name=f"{side} expert",
            colour=COLOURS[f"{side}_expert"],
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
    log_trajectory(rec, f"world/{name}/trajectory/{policy_label}", pose[:, :2], COLOURS["policy"])
    log_commands(rec, name, run)
    log_errors(rec, name, run, label=policy_label, colour=COLOURS["policy"])
    if compare is not None:
        _check_run(compare, f"{name} (compare)")
        other = np.asarray(compare["robot_pose"], np.float64)
        log_robot(rec, f"world/{name}/compare_robot", other, solid=False)
        log_trajectory(
            rec, f"world/{name}/trajectory/{compare_label}", other[:, :2], COLOURS["compare"]
        )
        log_errors(rec, name, compare, label=compare_label, colour=COLOURS["compare"])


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
