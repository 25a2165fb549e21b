"""The control-head refit, a stage of its own after a pose network's training: its control head
is re-initialised and fitted on the true poses (`fit.control_fit`), to the recorded labels or to
an expert's computed afresh near the goal. Run once per (epochs, expert) asked: a resumed or
rerun training refits only when those change."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from training.fit.config import TrainConfig
from training.fit.control_fit import refit_control, relabel_near_goal
from training.fit.step import loss_function
from training.fit.targets import TargetScale


def refit_is_asked(config: TrainConfig, state: dict[str, Any]) -> bool:
    """Whether this training's config asks for a refit its checkpoint has not had."""
    fit = state["control_fit"] or {}
    done = (fit.get("epochs"), fit.get("expert", "recorded"))  # older runs: recorded labels
    asked = (config.control_epochs, config.control_expert)
    return config.model.estimates_pose and bool(config.control_epochs) and done != asked


def refit_control_head(
    model: torch.nn.Module,
    config: TrainConfig,
    splits: dict,
    train: tuple,
    val: tuple,
    scale: TargetScale,
    task: str | None,
    *,
    validate: Callable[[], tuple[float, dict[str, float]]],
) -> dict[str, Any]:
    """Refit `model`'s control head, in place, on the training split `train` (data, targets in
    the trained scale); returns the refit's record with `validate()`'s loss and scores."""
    started = time.perf_counter()
    train_data, z_train = train
    z_control = z_train[:, :2]
    if config.control_expert != "recorded":
        wheels = relabel_near_goal(
            splits["train"].target.numpy(),
            train_data.robot_pose,
            train_data.goal_pose,
            expert=config.control_expert,
            task=task,
            raw=config.target == "expert_command",  # else the command as applied
        )
        z_control = scale.to_z(torch.from_numpy(wheels).to(z_train))
    refit_control(
        model,
        train_data.station,
        train_data.goal,
        z_control,
        epochs=config.control_epochs,
        seed=config.seed,
        loss_fn=loss_function(config.loss),
    )
    val_loss, scores = validate()
    return {
        "epochs": config.control_epochs,
        "expert": config.control_expert,
        "val_loss": val_loss,
        **scores,
        "seconds": time.perf_counter() - started,
    }
