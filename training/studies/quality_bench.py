"""`marxbot-mj bench train-to-quality`: wall time for each of the paper's networks to reach the
paper's offline validation R² (the original's squared correlation, linear and angular) for its
row, on this machine, training from scratch on a fresh 2000-run expert dataset.

By default the labels are the paper's (`experiments.PAPER_LABELS`): its own law's wheel speeds
before the clamp; `--expert smooth --target expert_command_clamped` measures on ours. The clock
runs from the start of `train()` (loading the data included) to the end of the first epoch
whose validation scores reach both of the row's numbers; training stops there. A row that does
not get there within `max_minutes` (or the recipe's epochs) reports null, with the best scores
it reached.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from marxbot_mj.bench import machine
from marxbot_mj.episode.runs import GenerateConfig
from training.fit.config import TrainConfig
from training.stages.experiment import DEFAULT_DATA, Timer, prepare_data
from training.stages.presets import PAPER_LABELS, PAPER_R2, PRESETS

ROWS = tuple(t for t in PRESETS["paper"].trainings if t.paper_key)


def bench_train_to_quality(
    *,
    rows: Sequence[str] | None = None,
    recipe: str = "ours",
    max_minutes: float = 15.0,
    data_runs: int = 2000,
    expert: str = PAPER_LABELS["expert"],
    target: str | None = PAPER_LABELS["target"],
    data_root: Path = DEFAULT_DATA,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train each row's network until it reaches the paper's R²; return the figures. `expert`
    and `target` (`TrainConfig.target`; None: the recipe's) make the labels: by default the
    paper's (`PAPER_LABELS`)."""
    from training.fit.train import train
    from training.net.checkpoint import load_checkpoint

    chosen = [t for t in ROWS if rows is None or t.name in rows]
    unknown = set(rows or ()) - {t.name for t in ROWS}
    if unknown:
        raise ValueError(f"unknown rows {sorted(unknown)}; choose from {[t.name for t in ROWS]}")
    timer = Timer(Path(tempfile.mkdtemp()) / "timings.json")
    entries = []
    for row in chosen:
        paper_linear, paper_angular = PAPER_R2[row.paper_key]
        data = prepare_data(
            GenerateConfig(replace(row.episode, expert=expert), runs=data_runs),
            data_root,
            timer,
            0,
        )
        config = TrainConfig(model=row.model, recipe=recipe, target=target, **row.train)
        deadline = 60 * max_minutes

        def reached(epoch: dict, lin=paper_linear, ang=paper_angular, deadline=deadline) -> bool:
            good = (
                epoch["val_r2_original_linear"] >= lin and epoch["val_r2_original_angular"] >= ang
            )
            return good or epoch["wall_s"] > deadline

        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            path = train(config, data, out, progress=False, until=reached, log=lambda *_: None)
            history = load_checkpoint(path).info["history"]
        hit = next(
            (
                h
                for h in history
                if h["val_r2_original_linear"] >= paper_linear
                and h["val_r2_original_angular"] >= paper_angular
            ),
            None,
        )

        def first(key: str, value: float, history=history) -> float | None:
            hit = next((h for h in history if h[f"val_r2_original_{key}"] >= value), None)
            return None if hit is None else round(hit["wall_s"], 1)

        entry = {
            "network": row.name,
            "station": row.episode.station,
            "loss": config.loss,
            "paper_r2_original": [paper_linear, paper_angular],
            "seconds_to_paper_r2": None if hit is None else round(hit["wall_s"], 1),
            "epochs_to_paper_r2": None if hit is None else hit["epoch"],
            # each half on its own: a row can meet the paper's angular R² and not its linear one
            "seconds_to_paper_r2_linear": first("linear", paper_linear),
            "seconds_to_paper_r2_angular": first("angular", paper_angular),
            "best_r2_original": [
                max(h["val_r2_original_linear"] for h in history),
                max(h["val_r2_original_angular"] for h in history),
            ],
            "epochs_run": len(history),
            "seconds_run": round(time.perf_counter() - started, 1),
        }
        entries.append(entry)
        got = "never" if hit is None else f"{entry['seconds_to_paper_r2']} s (epoch {hit['epoch']})"
        log(
            f"{row.name:26s} paper R² {paper_linear:.3f} / {paper_angular:.3f}: {got}; best "
            f"{entry['best_r2_original'][0]:.3f} / {entry['best_r2_original'][1]:.3f} in "
            f"{entry['epochs_run']} epochs"
        )
    return {
        "machine": {**machine(), "torch_threads": torch.get_num_threads()},
        "recipe": recipe,
        "expert": expert,
        "target": TrainConfig(recipe=recipe, target=target).target,
        "max_minutes": max_minutes,
        "networks": entries,
    }
