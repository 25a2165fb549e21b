"""Fitting a control MLP on the true relative poses (the goal and the station in the robot
frame, `training.net.pose_net.robot_frame`): the oracle's fit (`training.studies.oracle`), and
the second stage of training a network that estimates the station's pose, whose control head
is refitted so. At 16 epochs of the joint training that head is under-fitted (the same MLP
docks 63 % after 10 epochs on the true poses, 91 % after 30; docs/results/README.md, "How
precisely the station must be seen"); on the true poses it fits in one to two minutes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from marxbot_mj.world.constants import NEAR_GOAL_RELABEL_RADIUS as RELABEL_RADIUS
from training.net.pose_net import robot_frame

BATCH_SIZE = 256
LR = 1e-3
# m from the goal: our experts' near-goal law hands over at 12 cm (docking.NearGoalConfig), so
# beyond this every one of them commands the same far law


def mlp_forward(layers: Sequence[nn.Linear], x: torch.Tensor) -> torch.Tensor:
    """The layers with a ReLU between each and the next (as `PoseNet`'s control head)."""
    for layer in layers[:-1]:
        x = F.relu(layer(x))
    return layers[-1](x)


def fit_mlp(
    layers: Sequence[nn.Linear],
    x: torch.Tensor,
    z: torch.Tensor,
    *,
    epochs: int,
    seed: int,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = F.mse_loss,
) -> None:
    """Fit the layers (in place) to map `x` to `z`: Adam at a constant 1e-3, minibatches of 256
    reshuffled each epoch from `seed`."""
    params = [p for layer in layers for p in layer.parameters()]
    optimizer = torch.optim.Adam(params, lr=LR)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        for start in range(0, len(order), BATCH_SIZE):
            rows = order[start : start + BATCH_SIZE]
            loss = loss_fn(mlp_forward(layers, x[rows]), z[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()


def refit_control(
    model: nn.Module,
    station: torch.Tensor,
    goal: torch.Tensor,
    z: torch.Tensor,
    *,
    epochs: int,
    seed: int,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = F.mse_loss,
) -> None:
    """Re-initialise a pose network's control head (its control layers and fc3, from `seed`)
    and fit it on the true poses: `station` (N, 4) in the robot frame, `goal` (N, 4) in the
    station frame, to the commands `z` (N, 2) in the trained scale."""
    layers = [*model.control, model.fc3]
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        for layer in layers:
            layer.reset_parameters()
    x = robot_frame(station, goal).detach()
    with torch.enable_grad():
        fit_mlp(layers, x, z, epochs=epochs, seed=seed, loss_fn=loss_fn)


def fitted_labels(expert: str) -> str:
    """What a refit with `--control-expert expert` fits, in words (logs, model cards)."""
    if expert == "recorded":
        return "the dataset's commands"
    return f"the '{expert}' expert's commands within {RELABEL_RADIUS * 100:.0f} cm of the goal"


def relabel_near_goal(
    wheels: np.ndarray,
    robot_pose: np.ndarray,
    goal_pose: np.ndarray,
    *,
    expert: str,
    task: str,
    raw: bool = False,
) -> np.ndarray:
    """`wheels` (N, 2, m/s) with the rows within RELABEL_RADIUS of the goal replaced by the
    command of the expert called `expert` there, computed afresh for each state: clamped (what
    the expert applies), or before the clamp where `raw`. A memoryless network can fit these:
    the recorded ones near the goal carry the recording expert's memory (its back-off from a
    stall). Poses (N, 3) in the station frame."""
    from marxbot_mj.episode.rules import expert_config
    from marxbot_mj.expert.law import Expert

    robot_pose, goal_pose = np.asarray(robot_pose, np.float64), np.asarray(goal_pose, np.float64)
    near = np.flatnonzero(np.hypot(*(robot_pose[:, :2] - goal_pose[:, :2]).T) < RELABEL_RADIUS)
    out = np.array(wheels, dtype=np.float32, copy=True)
    if len(near):
        labeller = Expert(expert_config(expert, task))
        labeller.reset(len(near))
        # near the goal the station is always in sight (no search)
        seen = np.ones(len(near), bool)
        out[near] = labeller(robot_pose[near], goal_pose[near], sees_station=seen)[0 if raw else 1]
    return out
