"""Training figures as PNG: loss curves, and prediction against target for both velocities."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never opens a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from training.fit.metrics import UNITS, r2_original, r2_score, velocities  # noqa: E402

MAX_POINTS = 20000  # scatter plots subsample to this many points (seeded)


def plot_loss_curves(history: list[dict[str, Any]], path: str | Path, best_epoch: int) -> Path:
    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    ax.plot(epochs, [h["train_loss"] for h in history], label="train")
    ax.plot(epochs, [h["val_loss"] for h in history], label="validation")
    ax.axvline(best_epoch, color="grey", linestyle=":", label=f"best (epoch {best_epoch})")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.legend()
    return _save(fig, path)


def plot_scatter(
    prediction: np.ndarray, target: np.ndarray, path: str | Path, split: str = "validation"
) -> Path:
    """Linear and angular velocity, prediction against target, R² in the titles."""
    predicted, true = velocities(prediction), velocities(target)
    rows = np.arange(len(target))
    if len(rows) > MAX_POINTS:
        rows = np.sort(np.random.default_rng(0).choice(rows, MAX_POINTS, replace=False))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), constrained_layout=True)
    for ax, q in zip(axes, ("linear_velocity", "angular_velocity"), strict=True):
        t, p = true[q][rows], predicted[q][rows]
        ax.scatter(t, p, s=2, alpha=0.3, linewidths=0)
        lo, hi = float(min(t.min(), p.min())), float(max(t.max(), p.max()))
        ax.plot([lo, hi], [lo, hi], color="black", linewidth=0.8)
        ax.set_title(
            f"{q.replace('_', ' ')} ({split})\nR² {r2_score(predicted[q], true[q]):.3f}, "
            f"original's R² (corr²) {r2_original(predicted[q], true[q]):.3f}"
        )
        ax.set_xlabel(f"target ({UNITS[q]})")
        ax.set_ylabel(f"prediction ({UNITS[q]})")
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_rounds(rounds: list[dict[str, Any]], path: str | Path) -> Path:
    """DAgger: docking and strict success, and the median final error (position; heading
    where the rounds record it), after each round."""
    rounds = sorted(rounds, key=lambda r: r["round"])
    k = [r["round"] for r in rounds]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    left.plot(k, [100 * r["success_docking"] for r in rounds], "o-", label="docking (2 cm, 5°)")
    left.plot(k, [100 * r["success_strict"] for r in rounds], "s-", label="strict (1 mm, 0.5°)")
    left.set_ylabel("closed-loop success (%)")
    left.set_ylim(0, 100)
    errors = [1000 * r["final_position_error_m"] for r in rounds]
    right.plot(k, errors, "o-", label="position")
    if max(errors) > 10 * min(errors):  # a collapse spans decades; else a linear axis from 0
        right.set_yscale("log")
    else:
        right.set_ylim(0, 1.1 * max(errors))
    right.set_ylabel("median final position error (mm)")
    if all("final_heading_error_rad" in r for r in rounds):  # rounds written before lack it
        turned = right.twinx()
        heading = [math.degrees(r["final_heading_error_rad"]) for r in rounds]
        turned.plot(k, heading, "s--", color="tab:red", label="heading")
        turned.set_ylim(0, 1.1 * max(max(heading), 1.0))
        turned.set_ylabel("median final heading error (°)", color="tab:red")
        right.legend(
            [*right.get_lines(), *turned.get_lines()], ["position", "heading"], loc="center left"
        )
    for ax in (left, right):
        ax.set_xlabel("DAgger round (0: expert data only)")
        ax.set_xticks(k)
        ax.grid(True, linewidth=0.3, alpha=0.5)
    left.legend(loc="lower right")
    betas = ", ".join(f"{r['beta']:g}" for r in rounds)
    fig.suptitle(f"DAgger: the network of each round in closed loop (beta per round: {betas})")
    return _save(fig, path)
