"""Closed-loop metrics of a set of runs (a dataset folder), beside a reference set of the same
starts (the expert's). Pure numpy: the learned controller's runs and the expert's are datasets
of the same layout."""

from __future__ import annotations

from typing import Any

import numpy as np

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.expert.near_goal import goal_frame
from marxbot_mj.metrics.scores import command_scores, scores_by_band
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import docked as is_docked
from marxbot_mj.world.geometry import goal_reached, pose_errors


def check_same_runs(a: Dataset, b: Dataset) -> None:
    """Raise ValueError unless both datasets start the same runs from the same poses."""
    if a.num_runs != b.num_runs:
        raise ValueError(f"{a.path} has {a.num_runs} runs but {b.path} has {b.num_runs}")
    if not np.allclose(a.runs["initial_pose"], b.runs["initial_pose"], atol=1e-9):
        raise ValueError(f"{a.path} and {b.path} start their runs from different poses")


# (position m, heading rad) tolerances between the paper's strict one and our docking one.
TOLERANCES = (
    (C.GOAL_POSITION_TOLERANCE, C.GOAL_HEADING_TOLERANCE),
    (0.002, np.radians(1.0)),
    (0.005, np.radians(2.0)),
    (0.01, np.radians(5.0)),
    (C.DOCKING_POSITION_TOLERANCE, C.DOCKING_HEADING_TOLERANCE),
)


def tolerance_name(position: float, heading: float) -> str:
    """'1 mm, 0.5°'"""
    return f"{position * 1000:g} mm, {np.degrees(heading):g}°"


def _spread(values: np.ndarray) -> dict[str, float | None]:
    if len(values) == 0:
        return {"median": None, "q25": None, "q75": None, "p90": None}
    q25, median, q75, p90 = np.percentile(values, [25, 50, 75, 90])
    return {"median": float(median), "q25": float(q25), "q75": float(q75), "p90": float(p90)}


def path_lengths(ds: Dataset) -> np.ndarray:
    """(runs,) distance (m) driven by each run, from its recorded poses and its final pose."""
    poses = ds.steps(keys=["robot_pose"])["robot_pose"][:, :2]
    lengths = np.zeros(ds.num_runs)
    for i in range(ds.num_runs):
        start, end = ds.run_bounds(i)
        path = np.vstack([poses[start:end], ds.runs["final_pose"][i, :2]])
        lengths[i] = np.sum(np.hypot(*np.diff(path, axis=0).T))
    return lengths


def final_pose_in_goal_frame(ds: Dataset, docked: np.ndarray) -> dict[str, Any]:
    """Where the `docked` runs (bool per run) stop, in the goal's frame: along its axis (signed,
    > 0 past the goal), beside it and turned from it, and how many are within the strict
    tolerance on each count alone: which of the three keeps runs out of it."""
    x, y, th = goal_frame(ds.runs["final_pose"][docked], ds.runs["goal_pose"][docked])
    y, th = np.abs(y), np.abs(th)

    def share(inside: np.ndarray) -> float | None:
        return float(inside.mean()) if len(inside) else None

    return {
        "runs": len(x),
        "along_m": _spread(x),
        "past_fraction": share(x > 0),
        "beside_m": _spread(y),
        "turned_rad": _spread(th),
        "within_strict_along": share(np.abs(x) < C.GOAL_POSITION_TOLERANCE),
        "within_strict_beside": share(y < C.GOAL_POSITION_TOLERANCE),
        "within_strict_turned": share(th < C.GOAL_HEADING_TOLERANCE),
    }


def closed_loop_metrics(ds: Dataset, reference: Dataset | None = None) -> dict[str, Any]:
    """Metrics of the runs in `ds`; `reference` (the expert from the same starts) for ratios.

    Success is judged on the pose at the END of the run, the pose the robot is left in.
    """
    final_pos, final_head = pose_errors(ds.runs["final_pose"], ds.runs["goal_pose"])
    strict, docked = goal_reached(final_pos, final_head), is_docked(final_pos, final_head)
    steps = ds.steps(
        keys=[
            "station_contact",
            "applied_command",
            "expert_command_clamped",
            "position_error",
            "scan_distance",
        ]
    )
    touched = np.zeros(ds.num_runs, bool)
    np.logical_or.at(touched, ds.step_run_index(), steps["station_contact"])
    reached = ds.runs["reached"]
    seconds = ds.runs["steps_to_goal"][reached] * C.CONTROL_TIMESTEP
    lengths = path_lengths(ds)
    metrics: dict[str, Any] = {
        "runs": ds.num_runs,
        "success_strict": float(strict.mean()),  # 1 mm and 0.5 deg at the end (paper's tolerance)
        "success_docking": float(docked.mean()),  # 2 cm and 5 deg at the end
        "reached_strict_during_run": float(reached.mean()),
        "success_by_tolerance": {  # the curve between strict and docking success
            tolerance_name(p, h): float(((final_pos < p) & (final_head < h)).mean())
            for p, h in TOLERANCES
        },
        "final_position_error_m": _spread(final_pos),
        "final_heading_error_rad": _spread(final_head),
        "final_pose_in_goal_frame": final_pose_in_goal_frame(ds, docked),
        "time_to_goal_s": _spread(seconds),
        "station_contact_fraction": float(touched.mean()),
        "path_length_m": _spread(lengths),
        # The expert evaluated at every state the policy visited (DAgger-style labels).
        "command_vs_expert_along_own_trajectory": command_scores(
            steps["applied_command"], steps["expert_command_clamped"]
        ),
        "command_vs_expert_by_distance": scores_by_band(
            steps["applied_command"],
            steps["expert_command_clamped"],
            steps["position_error"],
            blank=np.all(steps["scan_distance"] >= C.SCAN_RANGE, axis=1),
        ),
    }
    if reference is not None:
        check_same_runs(ds, reference)
        ratio = lengths / np.maximum(path_lengths(reference), 1e-9)
        metrics["path_length_vs_reference"] = _spread(ratio)
    return metrics
