"""One optimisation step and what it needs: the losses (the paper's, ours, the pose and
near-goal weightings), Adam, the learning-rate schedule, the device and the allocator setting.
The training loop (`fit.train`) and the training benchmark both take them from here."""

from __future__ import annotations

import ctypes
import math
import platform
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from marxbot_mj.world.constants import NEAR_GOAL_WEIGHT_RADIUS
from training.fit.config import TrainConfig


def loss_function(name: str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The loss `name` on predictions and targets (in whatever scale both are given)."""
    # Smooth L1 with torch's default beta = 1 m/s, as the original; for wheel speeds of at most
    # 0.3 m/s it is half the MSE, so its loss values are not comparable to MSE runs'.
    return {"mse": F.mse_loss, "smooth_l1": F.smooth_l1_loss}[name]


def with_pose_loss(
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], weight: float
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """`loss_fn` on the command (the first 2 columns) plus `weight` times the MSE of the
    station's estimated pose (the 4 after them: `PoseNet.training_output`)."""

    def loss(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pose = F.mse_loss(prediction[:, 2:], target[:, 2:])
        return loss_fn(prediction[:, :2], target[:, :2]) + weight * pose

    return loss


def with_sample_weights(
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], columns: int = 2
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """`loss_fn` (an MSE on the command, the first `columns`: 2, or 2K for a chunk of K) with
    each sample's command error weighed by the target's last column, normalised to the batch's
    mean weight."""

    def loss(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        weight, target = target[:, -1:], target[:, :-1]
        root = (weight / weight.mean()).sqrt()
        c = columns
        prediction = torch.cat([prediction[:, :c] * root, prediction[:, c:]], 1)
        return loss_fn(prediction, torch.cat([target[:, :c] * root, target[:, c:]], 1))

    return loss


def near_goal_weights(position_error: np.ndarray, weight: float) -> torch.Tensor:
    """(N, 1): `weight` at states within NEAR_GOAL_WEIGHT_RADIUS of the goal, 1 elsewhere."""
    near = torch.from_numpy(np.asarray(position_error) < NEAR_GOAL_WEIGHT_RADIUS)
    return torch.where(near, weight, 1.0).to(torch.float32)[:, None]


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda, but torch sees no CUDA device; use --device cpu or auto")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def keep_freed_memory() -> bool:
    """Ask glibc to reuse freed memory instead of returning it to the OS at every free.

    Training allocates and frees hundreds of MB of activations per step; by default glibc maps
    each from the OS afresh and the kernel then zeroes every page on first touch, which cost the
    eager loop more than half its time on the 2-core CPU (docs/TRAINING.md, "Speed"). Changes
    process-wide allocator settings; a no-op where the C library is not glibc.
    """
    if platform.system() != "Linux" or not platform.libc_ver()[0] == "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_max = -1, -4  # from malloc.h
    return bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold, 2**30))


def adam(model: torch.nn.Module, lr: float) -> torch.optim.Adam:
    """The training loop's optimiser: Adam, as torch's fused kernel where there is one (CPU,
    CUDA): one pass over each parameter instead of a dozen element-wise ops, which took 8 % of
    a baseline step at batch 256 on the 2-core CPU. Its updates differ from the unfused ones'
    in the last bit (a different order of the same operations)."""
    fused = all(p.device.type in ("cpu", "cuda") for p in model.parameters())
    return torch.optim.Adam(model.parameters(), lr=lr, fused=fused or None)


def train_step(model, optimizer, loss_fn, scan, goal, target, turns=None) -> float:
    """One Adam step on one batch (its scans turned by `turns` rays, `ScanNet.forward_parts`);
    returns the batch's loss. (The benchmark times this.)"""
    optimizer.zero_grad(set_to_none=True)
    loss = loss_fn(model.training_output(scan, goal, turns), target)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def learning_rate(config: TrainConfig, step: int, total: int) -> float:
    """The rate at optimiser step `step` of `total`: a linear warm-up, then constant or a
    cosine decay to zero at the last step."""
    fraction = step / max(total, 1)
    if config.warmup and fraction < config.warmup:
        return config.lr * max(fraction / config.warmup, 1e-3)
    if config.schedule == "constant":
        return config.lr
    done = min((fraction - config.warmup) / max(1 - config.warmup, 1e-9), 1.0)
    return config.lr * 0.5 * (1 + math.cos(math.pi * done))
