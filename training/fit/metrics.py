"""Offline metrics: loss and R² of the wheel speeds and of the robot's linear/angular velocity.

Two numbers per quantity, because the paper's table used the second:

* `r2`: the coefficient of determination, 1 - SS_res / SS_tot of prediction against target;
* `r2_original`: the original's "R²", the score of a linear regression of prediction on target,
  which equals the squared Pearson correlation. It forgives any linear miscalibration (a network
  that predicts half the target speed scores 1), so it is >= `r2` and not comparable to it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from marxbot_mj.metrics.scores import r2_score
from marxbot_mj.metrics.scores import squared_correlation as r2_original
from marxbot_mj.metrics.scores import velocities as wheel_velocities
from marxbot_mj.world.constants import AXLE
from training.fit.data import SplitData

QUANTITIES = ("linear_velocity", "angular_velocity", "left_wheel", "right_wheel")
UNITS = {
    "linear_velocity": "m/s",
    "angular_velocity": "rad/s",
    "left_wheel": "m/s",
    "right_wheel": "m/s",
}
DEFINITIONS = {
    "r2": "coefficient of determination 1 - SS_res/SS_tot",
    "r2_original": "the original's R²: score of a linear regression of prediction on target "
    "(= squared Pearson correlation)",
    "linear_velocity": "(left + right) / 2, m/s",
    "angular_velocity": f"(right - left) / {AXLE}, rad/s",
}


def velocities(wheels: np.ndarray) -> dict[str, np.ndarray]:
    """(N, 2) left/right m/s -> each quantity of QUANTITIES, (N,)."""
    wheels = np.asarray(wheels, dtype=np.float64)
    linear, angular = wheel_velocities(wheels)
    return {
        "linear_velocity": linear,
        "angular_velocity": angular,
        "left_wheel": wheels[:, 0],
        "right_wheel": wheels[:, 1],
    }


def regression_metrics(prediction: np.ndarray, target: np.ndarray) -> dict[str, dict[str, float]]:
    predicted, true = velocities(prediction), velocities(target)
    return {
        q: {
            "r2": r2_score(predicted[q], true[q]),
            "r2_original": r2_original(predicted[q], true[q]),
            "rmse": float(np.sqrt(np.mean((predicted[q] - true[q]) ** 2))),
        }
        for q in QUANTITIES
    }


@torch.inference_mode()
def predict(model: torch.nn.Module, split: SplitData, batch_size: int = 16384) -> torch.Tensor:
    """(N, 2) predictions in eval mode, in split order."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    out = []
    for scan, goal, _ in split.batches(batch_size):
        goal = None if goal is None else goal.to(device)
        out.append(model(scan.to(device), goal).cpu())
    model.train(was_training)
    return torch.cat(out)


def evaluate(
    model: torch.nn.Module,
    splits: dict[str, SplitData],
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    batch_size: int = 16384,
) -> tuple[dict[str, dict], dict[str, torch.Tensor]]:
    """Metrics per split, and the predictions they came from."""
    metrics, predictions = {}, {}
    for name, split in splits.items():
        prediction = predict(model, split, batch_size)
        predictions[name] = prediction
        metrics[name] = {
            "samples": len(split),
            "loss": float(loss_fn(prediction, split.target.cpu())),
            **regression_metrics(prediction.numpy(), split.target.cpu().numpy()),
        }
    return metrics, predictions


def format_table(metrics: dict[str, dict]) -> str:
    """A plain-text table: split, loss, then R² and the original's R² per velocity."""
    head = f"{'split':<11}{'samples':>9}{'loss':>11}"
    for q in ("linear", "angular"):
        head += f"{'R² ' + q:>14}{'orig. R²':>10}"
    lines = [head]
    for split, m in metrics.items():
        line = f"{split:<11}{m['samples']:>9}{m['loss']:>11.3e}"
        for q in ("linear_velocity", "angular_velocity"):
            line += f"{m[q]['r2']:>14.3f}{m[q]['r2_original']:>10.3f}"
        lines.append(line)
    lines.append(
        "R²: 1 - SS_res/SS_tot; orig. R²: the original's (squared correlation), as in "
        "the paper's table"
    )
    return "\n".join(lines)


def format_bands(bands: dict[str, dict[str, float]]) -> str:
    """A plain-text table of R² by distance to the goal (`metrics.scores.scores_by_band`)."""
    lines = [
        f"{'distance to goal':<22}{'samples':>9}{'R² linear':>11}{'R² angular':>12}"
        f"{'share of linear error':>23}"
    ]
    for name, scores in bands.items():
        lin, ang = scores.get("r2_linear", float("nan")), scores.get("r2_angular", float("nan"))
        share = scores.get("linear_error_share")  # absent from metrics written before it
        share = float("nan") if share is None else share
        lines.append(f"{name:<22}{scores['samples']:>9}{lin:>11.3f}{ang:>12.3f}{share:>23.1%}")
    return "\n".join(lines)
