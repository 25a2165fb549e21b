"""A trained network as a closed-loop policy: batched observations in, wheel speeds out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from marxbot_mj.expert.law import clamp_keeping_curvature
from marxbot_mj.world.constants import MAX_WHEEL_SPEED
from training.fit.data import scan_features
from training.net.checkpoint import load_checkpoint, load_model


class NetworkPolicy:
    """`policy(obs)` -> (N, 2) float64 left/right wheel speeds (m/s), clamped to +-0.30.

    `obs` has `scan_distance (N, 180)`, `scan_colour (N, 180, 3)` and `goal (N, 4)` (x, y,
    cos yaw, sin yaw in the station frame; read only by goal-conditioned networks).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        device: str | torch.device = "cpu",
        info: dict[str, Any] | None = None,
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.info = info or {}
        self.is_goal_conditioned = bool(model.config.goal_conditioned)
        # A network that learned the law's output before the clamp (the paper recipe's label)
        # is clamped as that output was, keeping the curvature; one that learned a clamped
        # label only exceeds ±0.30 m/s by its error, and is cut there per wheel.
        target = self.info.get("train", {}).get("target")
        self.keeps_curvature = target == "expert_command"

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> NetworkPolicy:
        checkpoint = load_checkpoint(path)
        return cls(load_model(checkpoint, device=device), device, checkpoint.info)

    def reset(self, n_runs: int) -> None:
        """Start of a batch of runs: the network is feed-forward, so nothing to clear."""
        self.n_runs = n_runs

    @torch.inference_mode()
    def __call__(self, obs: Any) -> np.ndarray:
        scan = torch.from_numpy(scan_features(obs.scan_distance, obs.scan_colour)).to(self.device)
        goal = None
        if self.is_goal_conditioned:
            goal = torch.as_tensor(np.asarray(obs.goal, dtype=np.float32), device=self.device)
        speeds = self.model(scan.transpose(1, 2), goal)
        if self.keeps_curvature:
            return clamp_keeping_curvature(speeds.double().cpu().numpy(), MAX_WHEEL_SPEED)
        speeds = speeds.clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
        return speeds.double().cpu().numpy()
