"""Ours for Task 2: the paper's trunk (`ScanNet`'s convs, fc1, fc2) estimates the station's pose in
the robot frame from the scan; composed with the goal (station frame) by `robot_frame()`, with no
learned weights, it gives the goal in the robot frame, and a control MLP maps both to the wheel
speeds (docs/TRAINING.md). fc2 -> pose (4) -> robot_frame (8) -> fc 256 -> fc 256 -> fc 128 ->
fc3 (2)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from training.net.config import ModelConfig
from training.net.scan_net import HIDDEN, OUTPUT_SIZE, SCAN_SIZE, ScanNet

# fc2 -> the station's pose in the robot frame (x, y m, cos, sin of its heading); the control
# MLP's widths are also the oracle's (training.studies.oracle, fitted on the true poses).
POSE_SIZE = 4
CONTROL_HIDDEN = (256, 256, 128)


def robot_frame(station: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """(N, 8): the goal and the station's origin pose in the robot frame, from the station's
    pose in the robot frame (N, 4: x, y, cos, sin; the heading's cos and sin are normalised)
    and the goal in the station frame (N, 4: x, y, cos, sin)."""
    x, y, c, s = station.unbind(1)
    norm = torch.sqrt(c * c + s * s).clamp_min(1e-3)
    c, s = c / norm, s / norm
    gx, gy, gc, gs = goal.unbind(1)
    goal_in_robot = [x + c * gx - s * gy, y + s * gx + c * gy, c * gc - s * gs, s * gc + c * gs]
    return torch.stack([*goal_in_robot, x, y, c, s], 1)


def roll_scans(scan: torch.Tensor, turns: torch.Tensor) -> torch.Tensor:
    """Scans (B, C, 180) as the robot would see them turned `turns` (B,) rays counter-clockwise:
    ray i shows what ray i + turn showed (scanner.RAY_ANGLES; the scanner sits on the axis)."""
    index = (torch.arange(SCAN_SIZE, device=scan.device) + turns[:, None]) % SCAN_SIZE
    return scan.gather(2, index[:, None, :].expand(-1, scan.shape[1], -1))


def turn_back(station: torch.Tensor, turns: torch.Tensor) -> torch.Tensor:
    """A station pose (B, 4: x, y, cos, sin) in the frame of a robot turned `turns` rays
    counter-clockwise -> the same pose in the unturned robot's frame."""
    angle = turns.to(station.dtype) * (2 * math.pi / SCAN_SIZE)
    ca, sa = torch.cos(angle), torch.sin(angle)
    x, y, c, s = station.unbind(1)
    return torch.stack([ca * x - sa * y, sa * x + ca * y, ca * c - sa * s, sa * c + ca * s], 1)


class PoseNet(ScanNet):
    """`ScanNet`'s trunk, the station's pose estimated after fc2, a control MLP on the goal in
    the robot frame."""

    def _build_head(self) -> None:
        self.pose = nn.Linear(HIDDEN[1], POSE_SIZE)
        sizes = (2 * POSE_SIZE, *CONTROL_HIDDEN)
        self.control = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.fc3 = nn.Linear(CONTROL_HIDDEN[-1], OUTPUT_SIZE)

    def forward_parts(
        self,
        scan: torch.Tensor,
        goal: torch.Tensor | None = None,
        turns: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Wheel speeds (B, 2), and the station's pose in the robot frame that the network
        estimated from the scan (B, 4). `turns` (B,): see `estimate`."""
        self._check_inputs(scan, goal)
        station = self.estimate(scan, turns)
        h = robot_frame(station, goal)
        for layer in self.control:
            h = F.relu(layer(h))
        return self.fc3(h), station

    def estimate(self, scan: torch.Tensor, turns: torch.Tensor | None = None) -> torch.Tensor:
        """A pose network's estimate of the station's pose in the robot frame (B, 4). With
        `turns` (B,) it sees each scan turned that many rays (`roll_scans`) and turns its
        estimate back (training with --turn-scans). Without, in eval mode, it averages the
        estimates of `estimate_turns` copies of the scan turned evenly round. Their errors
        differ (the features shift by whole positions only every `total_stride` rays, and fc1
        weighs each bearing apart), so their mean is finer."""
        if turns is not None and (turns.shape != (len(scan),) or turns.is_floating_point()):
            raise ValueError(
                f"turns must be whole rays, one per scan: ({len(scan)},) integers, got "
                f"{tuple(turns.shape)} {turns.dtype}"
            )
        if turns is None and self.config.estimate_turns > 1 and not self.training:
            copies, n = self.config.estimate_turns, len(scan)
            turns = torch.arange(copies, device=scan.device) * SCAN_SIZE // copies
            turns = turns.repeat_interleave(n)
            return self.estimate(scan.repeat(copies, 1, 1), turns).view(copies, n, -1).mean(0)
        if turns is not None:
            scan = roll_scans(scan, turns)
        station = self.pose(self.dropout(F.relu(self.fc2(self._fc1(self.scan_input(scan))))))
        return station if turns is None else turn_back(station, turns)


def network(config: ModelConfig) -> ScanNet:
    """The network of one of the paper's conv stacks: `PoseNet` where the goal joins through
    the station's estimated pose, else `ScanNet`."""
    return PoseNet(config) if config.estimates_pose else ScanNet(config)
