"""How well commands match a reference: R² (ours) and the original's "R²", per velocity.

Pure numpy, shared by the offline metrics (`training.fit.metrics`) and the closed-loop ones.
"""

from __future__ import annotations

import numpy as np

from marxbot_mj.world import constants as C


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


# Distance-to-goal bands (m) in which the commands are scored: where the expert's command is
# hard to predict from the scan shows up as a band's low R² (docs/TRAINING.md).
BANDS = ((0.0, 0.02), (0.02, 0.1), (0.1, 0.5), (0.5, np.inf))


def scores_by_band(
    prediction: np.ndarray,
    target: np.ndarray,
    position_error: np.ndarray,
    blank: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """R² (ours and the original's) of linear and angular velocity in each band of distance to
    the goal, and (`blank`: rows whose scan hit nothing within its range) for those; with
    sample counts, the RMS error and the targets' standard deviation (m/s, rad/s), which say
    what a low R² means where the targets hardly vary (at the goal), and the gain: the slope
    of the prediction regressed on the target (how much of the expert's command it gives).
    A last row holds the targets with a wheel at the ±0.30 m/s clamp (or beyond it, for the
    law's raw output), where the clamped label's linear speed is set by the curvature;
    `linear_error_share` is the fraction of all rows' squared linear-speed error that falls in
    a row's samples."""
    position_error = np.asarray(position_error)
    masks = {f"{lo:g}-{hi:g} m": (position_error >= lo) & (position_error < hi) for lo, hi in BANDS}
    if blank is not None:
        masks["nothing within 1.5 m"] = np.asarray(blank, bool)
    masks["a wheel at the clamp"] = np.abs(target).max(axis=1) >= C.MAX_WHEEL_SPEED - 1e-6
    linear_error = (velocities(prediction)[0] - velocities(target)[0]) ** 2
    total = float(linear_error.sum())
    out = {}
    for name, mask in masks.items():
        scores = command_scores(prediction[mask], target[mask]) if mask.sum() > 1 else {}
        out[name] = {
            "samples": int(mask.sum()),
            **{k: v for k, v in scores.items() if "linear" in k or "angular" in k},
            "linear_error_share": float(linear_error[mask].sum()) / total if total else None,
        }
        if mask.sum() > 1:
            pairs = zip(velocities(prediction[mask]), velocities(target[mask]), strict=True)
            for kind, (p, t) in zip(("linear", "angular"), pairs, strict=True):
                out[name][f"rmse_{kind}"] = float(np.sqrt(np.mean((p - t) ** 2)))
                out[name][f"target_std_{kind}"] = float(np.std(t))
                var = float(np.var(t))
                out[name][f"gain_{kind}"] = (
                    float(np.cov(p, t, bias=True)[0, 1] / var) if var else None
                )
    return out
