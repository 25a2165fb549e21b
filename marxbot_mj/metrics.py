"""Closed-loop metrics of a set of runs (a dataset folder), and the R² scores shared with training.

Pure numpy: the learned controller's runs and the expert's are datasets of the same layout.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from marxbot_mj import constants as C
from marxbot_mj.dataset import Dataset
from marxbot_mj.tasks import pose_errors

DOCKING_POSITION_TOLERANCE = 0.02  # m: a practical docking tolerance (ours)
DOCKING_HEADING_TOLERANCE = math.radians(5.0)


def velocities(wheels: np.ndarray, axle: float = C.AXLE) -> tuple[np.ndarray, np.ndarray]:
    """Linear (l + r)/2 in m/s and angular (r - l)/axle in rad/s of (..., 2) wheel speeds."""
    wheels = np.asarray(wheels, dtype=np.float64)
    return (wheels[..., 0] + wheels[..., 1]) / 2, (wheels[..., 1] - wheels[..., 0]) / axle


def r2_score(prediction: np.ndarray, target: np.ndarray) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot (can be negative)."""
    prediction, target = np.asarray(prediction, np.float64), np.asarray(target, np.float64)
    ss_tot = np.sum((target - target.mean()) ** 2)
    if ss_tot == 0:
        return float("nan")
    return float(1 - np.sum((target - prediction) ** 2) / ss_tot)


def squared_correlation(prediction: np.ndarray, target: np.ndarray) -> float:
    """The original project's "R²": the score of a linear regression of prediction on target."""
    prediction, target = np.asarray(prediction, np.float64), np.asarray(target, np.float64)
    if prediction.std() == 0 or target.std() == 0:
        return float("nan")
    return float(np.corrcoef(prediction, target)[0, 1] ** 2)


def command_scores(prediction: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """R² (ours) and squared correlation (the original's) of (N, 2) wheel commands."""
    scores: dict[str, float] = {}
    pred_v, pred_w = velocities(prediction)
    true_v, true_w = velocities(target)
    pairs = {
        "linear": (pred_v, true_v),
        "angular": (pred_w, true_w),
        "left": (prediction[:, 0], target[:, 0]),
        "right": (prediction[:, 1], target[:, 1]),
    }
    for name, (p, t) in pairs.items():
        scores[f"r2_{name}"] = r2_score(p, t)
        scores[f"original_r2_{name}"] = squared_correlation(p, t)
    return scores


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


def closed_loop_metrics(ds: Dataset, reference: Dataset | None = None) -> dict[str, Any]:
    """Metrics of the runs in `ds`; `reference` (the expert from the same starts) for ratios.

    Success is judged on the pose at the END of the run, the pose the robot is left in.
    """
    final_pos, final_head = pose_errors(ds.runs["final_pose"], ds.runs["goal_pose"])
    strict = (final_pos < C.GOAL_POSITION_TOLERANCE) & (final_head < C.GOAL_HEADING_TOLERANCE)
    docked = (final_pos < DOCKING_POSITION_TOLERANCE) & (final_head < DOCKING_HEADING_TOLERANCE)
    steps = ds.steps(keys=["station_contact", "applied_command", "expert_command_clamped"])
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
        "final_position_error_m": _spread(final_pos),
        "final_heading_error_rad": _spread(final_head),
        "time_to_goal_s": _spread(seconds),
        "station_contact_fraction": float(touched.mean()),
        "path_length_m": _spread(lengths),
        # The expert evaluated at every state the policy visited (DAgger-style labels).
        "command_vs_expert_along_own_trajectory": command_scores(
            steps["applied_command"], steps["expert_command_clamped"]
        ),
    }
    if reference is not None:
        if not np.allclose(reference.runs["initial_pose"], ds.runs["initial_pose"]):
            raise ValueError("the reference runs do not start from the same poses")
        ratio = lengths / np.maximum(path_lengths(reference), 1e-9)
        metrics["path_length_vs_reference"] = _spread(ratio)
    return metrics
