"""Fitting a control MLP on the true relative poses (the goal and the station in the robot
frame, `training.models.robot_frame`): the oracle's fit (`training.oracle`), and the second
stage of training a network that estimates the station's pose, whose control head is refitted
so. At 16 epochs of the joint training that head is under-fitted (the same MLP docks 63 % after
10 epochs on the true poses, 91 % after 30; docs/results/README.md, "How precisely the station
must be seen"); on the true poses it fits in about a minute.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from training.models import robot_frame

BATCH_SIZE = 256
LR = 1e-3


def mlp_forward(layers: Sequence[nn.Linear], x: torch.Tensor) -> torch.Tensor:
    """The layers with a ReLU between each and the next (as `ScanNet`'s control head)."""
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
