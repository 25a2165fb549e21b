"""What a finished training run leaves for people: metrics.json, figures/ and README.md."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from marxbot_mj.metrics.scores import scores_by_band
from marxbot_mj.world.constants import SCAN_RANGE
from training.fit.config import TrainConfig
from training.fit.figures import plot_loss_curves, plot_scatter
from training.fit.metrics import DEFINITIONS, evaluate, format_bands, format_table


def report(
    model,
    splits,
    config: TrainConfig,
    state: dict[str, Any],
    out: Path,
    loss_fn: Callable,
    checkpoint: Path,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """metrics.json, figures/ and README.md of a finished run; prints the metrics table.
    metrics.json records the checkpoint's hash, so a rerun that changed nothing keeps them."""
    metrics, predictions = evaluate(model, splits, loss_fn, config.batch_size)
    validation = splits.get("validation")
    if validation is not None and validation.position_error is not None:
        blank = (validation.scan[..., 3] >= SCAN_RANGE).all(dim=1).numpy()
        metrics["validation"]["by_distance"] = scores_by_band(
            predictions["validation"].numpy(),
            validation.target.numpy(),
            validation.position_error,
            blank=blank,
        )
    document = {
        "model": config.model.name,
        "loss_function": config.loss,
        "best_epoch": state["best_epoch"],
        "epochs": len(state["history"]),
        "stopped": state["stopped"],
        "definitions": DEFINITIONS,
        "splits": metrics,
        "checkpoint_sha256": _file_sha256(checkpoint),
    }
    (out / "metrics.json").write_text(json.dumps(document, indent=2))
    figures = [
        plot_loss_curves(state["history"], out / "figures" / "loss_curves.png", state["best_epoch"])
    ]
    for split in ("validation", "test"):
        if split in predictions:
            figures.append(
                plot_scatter(
                    predictions[split].numpy(),
                    splits[split].target.numpy(),
                    out / "figures" / f"scatter_{split}.png",
                    split,
                )
            )
    table = format_table(metrics)
    if "by_distance" in metrics.get("validation", {}):
        table += "\n\nValidation, by distance to the goal (R² ours):\n"
        table += format_bands(metrics["validation"]["by_distance"])
    log(table)
    (out / "README.md").write_text(
        f"# Training run: {config.model.name}, {config.loss}\n\n"
        f"Stopped ({state['stopped']}) after {len(state['history'])} epochs; best epoch "
        f"{state['best_epoch']} (validation loss {state['best_val_loss']:.4e}), whose weights "
        "are `model/*` in checkpoint.safetensors.\n\n```\n"
        + table
        + "\n```\n\n"
        + "".join(f"![{p.stem}](figures/{p.name})\n" for p in figures)
    )
    return document


def report_is_current(out: Path, checkpoint: Path) -> bool:
    """Whether `out`'s metrics.json and README.md were written for this very checkpoint (scoring
    every split again takes minutes for a large aggregated dataset)."""
    try:
        document = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return False
    current = document.get("checkpoint_sha256") == _file_sha256(checkpoint)
    return current and (out / "README.md").exists()


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
