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

# Rows per forward pass. The float rounding of the conv and matmul kernels follows the shape of
# the batch they are given (measured, torch 2.13 CPU, AVX-512: a matmul of fewer than about 10
# rows rounds the rows after the last multiple of 4 otherwise than the same rows among 64; a
# conv of one row otherwise than among two), so the network runs on chunks of exactly this many
# rows, the last one padded. Every row then goes through kernels of one shape, at a position in
# the chunk that does not change its bits (a multiple of the matmul's row blocks), with results
# that do not depend on torch's thread count (tests/test_batch_invariance.py checks both on the
# machine it runs on): a run's commands, and so its trajectory, do not depend on the other runs
# in the batch nor on how many there are. 64: closed-loop evaluations run at about the speed of
# one pass over all rows; the pose network's 4 turned copies of a chunk are one pass of its conv
# stack (training.net.cpu_conv.CHUNK).
ROWS_PER_PASS = 64


class NetworkPolicy:
    """`policy(obs)` -> (N, 2) float64 left/right wheel speeds (m/s), clamped to +-0.30.

    `obs` has `scan_distance (N, 180)`, `scan_colour (N, 180, 3)` and `goal (N, 4)` (x, y,
    cos yaw, sin yaw in the station frame; read only by goal-conditioned networks), and may
    have `active (N,)`: then only those rows are evaluated (the others' speeds are 0).

    Each row's speeds are the same bits whatever the other rows are (the network runs on
    fixed-size chunks, `ROWS_PER_PASS`), so a run drives the same in a batch of any size.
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
        self.rows_per_pass = ROWS_PER_PASS

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> NetworkPolicy:
        checkpoint = load_checkpoint(path)
        return cls(load_model(checkpoint, device=device), device, checkpoint.info)

    def reset(self, n_runs: int) -> None:
        """Start of a batch of runs: the network is feed-forward, so nothing to clear."""
        self.n_runs = n_runs

    @torch.inference_mode()
    def __call__(self, obs: Any) -> np.ndarray:
        n = len(obs.scan_distance)
        active = getattr(obs, "active", None)
        rows = np.arange(n) if active is None else np.flatnonzero(active)
        speeds = np.zeros((n, 2))
        if len(rows) == 0:
            return speeds
        # Pad to whole chunks with copies of the last row (valid inputs, outputs dropped).
        chunk = self.rows_per_pass
        padded = np.concatenate([rows, np.full(-len(rows) % chunk, rows[-1])])
        scan = scan_features(obs.scan_distance[padded], obs.scan_colour[padded])
        scan = torch.from_numpy(scan).to(self.device).transpose(1, 2)
        goal = None
        if self.is_goal_conditioned:
            goal = np.asarray(obs.goal, dtype=np.float32)[padded]
            goal = torch.from_numpy(goal).to(self.device)
        out = []
        for start in range(0, len(rows), chunk):
            part = slice(start, start + chunk)
            out.append(self.model(scan[part], None if goal is None else goal[part]))
        wheels = torch.cat(out)[: len(rows)]
        if self.keeps_curvature:
            speeds[rows] = clamp_keeping_curvature(wheels.double().cpu().numpy(), MAX_WHEEL_SPEED)
        else:
            wheels = wheels.clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
            speeds[rows] = wheels.double().cpu().numpy()
        return speeds
