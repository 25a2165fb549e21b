"""The paper's networks: a 360° scan (and the goal, in Task 2) in, two wheel speeds (m/s) out.

Input `scan` is (B, 4, 180): channels R, G, B, distance (m); ray i at angle -pi + i*2pi/180 in the
robot frame, index 90 straight ahead. Input `goal` is (B, 4): x, y (m), cos yaw, sin yaw in the
station frame. Output (B, 2): left and right wheel rim speed (m/s).

Two forward paths compute the same function with the same parameters:

* the reference path: plain torch modules (`nn.Conv1d(padding_mode="circular")`, `F.pad` +
  `max_pool1d`), used on GPUs and kept as the definition the tests compare against;
* the CPU path (`training.net.cpu_conv`): the conv stack as oneDNN convolutions on channels-last
  views with a hand-written backward, several times faster on CPU than the modules
  (docs/TRAINING.md, "Speed").
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from training.net.config import ModelConfig
from training.net.cpu_conv import fast_features, plan
from training.net.scan_repair import repair_gaps

SCAN_CHANNELS = 4  # R, G, B, distance (docs/PAPER.md, "Networks")
DISTANCE = 3  # the range channel
SCAN_SIZE = 180  # rays over 360°
GOAL_SIZE = 4  # x, y, cos yaw, sin yaw (ours; the original fed raw x, y, yaw)
OUTPUT_SIZE = 2  # left, right wheel speed, m/s
HIDDEN = (128, 128)  # fc1, fc2 widths (paper)

# (out channels, kernel, stride) per conv; padding kernel // 2, circular (paper's table)
CONVS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "baseline": ((16, 5, 2), (32, 5, 2), (32, 5, 1)),
    "maxpool": ((32, 5, 2), (96, 5, 2), (96, 5, 1)),
}
# max pool after conv index i as (i, kernel, stride, circular padding) (paper's table)
POOLS: dict[str, tuple[int, int, int, int] | None] = {"baseline": None, "maxpool": (1, 3, 3, 1)}


class ScanNet(nn.Module):
    """The paper's networks: BatchNorm1d(4) -> circular 1-D convs (+ max pool) -> fc 128 ->
    fc 128 -> fc 2, the goal (Task 2) joining fc1's input. Ours that estimates the station's
    pose on the same trunk: `training.net.pose_net.PoseNet`."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.norm = nn.BatchNorm1d(SCAN_CHANNELS)  # learned per-channel scale and shift
        self.convs = nn.ModuleList()
        self.pool = POOLS[config.arch]
        channels, length = SCAN_CHANNELS, SCAN_SIZE
        for index, (out_channels, kernel, stride) in enumerate(CONVS[config.arch]):
            self.convs.append(
                nn.Conv1d(
                    channels, out_channels, kernel, stride, kernel // 2, padding_mode="circular"
                )
            )
            channels, length = out_channels, (length - 1) // stride + 1
            if self.pool and self.pool[0] == index:
                _, k, s, p = self.pool
                length = (length + 2 * p - k) // s + 1
        self.feature_shape = (channels, length)  # (C, L) of the last conv: (32, 45) / (96, 15)
        goal = goal_columns(config)
        self.fc1 = nn.Linear(channels * length + goal[0], HIDDEN[0])
        self.fc2 = nn.Linear(HIDDEN[0] + goal[1], HIDDEN[1])
        self._build_head()
        self.dropout = nn.Dropout(config.dropout)
        # The CPU path; switch off to run the reference modules (the tests compare the two).
        self.use_fast_path = True
        self._plan = plan(CONVS[config.arch], self.pool, SCAN_SIZE)

    def _build_head(self) -> None:
        """The layers after fc2 (made here, in this order, so that a seed gives the same
        initial weights as it always did)."""
        self.fc3 = nn.Linear(HIDDEN[1] + goal_columns(self.config)[2], OUTPUT_SIZE)

    def scan_input(self, scan: torch.Tensor) -> torch.Tensor:
        """The scan as the convs see it: the range channel as given (m) or inverted (1/m, where
        1 mm at 20 cm moves the input 10x as much, relative to its spread, as in metres); with
        `colour_from`, the colours faded out for near hits; with `repair_gaps`, lost returns
        filled in first (`scan_repair`)."""
        config = self.config
        scan = repair_gaps(scan, config.repair_gaps)
        if config.scan_input == "distance" and not config.colour_from:
            return scan
        colour, distance = scan[:, :DISTANCE], scan[:, DISTANCE:]
        if config.colour_from:
            colour = colour * ((distance - config.colour_from) / config.colour_fade).clamp(0, 1)
        if config.scan_input == "inverse":
            distance = distance.clamp_min(0.01).reciprocal()
        return torch.cat([colour, distance], 1)

    def features(self, scan: torch.Tensor) -> torch.Tensor:
        """The last conv's output after its ReLU, (B, C, L), by the reference modules."""
        h = self.norm(scan)
        for index, conv in enumerate(self.convs):
            h = F.relu(conv(h))
            if self.pool and self.pool[0] == index:
                _, k, s, p = self.pool
                h = F.max_pool1d(F.pad(h, (p, p), mode="circular"), k, s)
        return h

    def _fast(self, scan: torch.Tensor) -> bool:
        return (
            self.use_fast_path
            and scan.device.type == "cpu"
            and scan.dtype in (torch.float32, torch.float64)  # float64: the tests' exact check
            and not scan.requires_grad
            and self._plan is not None
            and self.norm.track_running_stats
        )

    def forward(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """Wheel speeds (B, 2), m/s."""
        return self.forward_parts(scan, goal)[0]

    def training_output(
        self, scan: torch.Tensor, goal: torch.Tensor | None, turns: torch.Tensor | None = None
    ) -> torch.Tensor:
        """What the training loss sees: the wheel speeds, and where the network estimates the
        station's pose, that estimate after them (B, 2 + 4)."""
        speeds, station = self.forward_parts(scan, goal, turns)
        return speeds if station is None else torch.cat([speeds, station], 1)

    def forward_parts(
        self,
        scan: torch.Tensor,
        goal: torch.Tensor | None = None,
        turns: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Wheel speeds (B, 2), and the station's pose where the network estimates it (None
        here: `PoseNet`). `turns`: for networks that estimate the pose only."""
        self._check_inputs(scan, goal)
        if turns is not None:
            raise ValueError("turns need a network that estimates the station's pose")
        h = self._fc1(self.scan_input(scan), goal)
        return self.fc3(self.dropout(F.relu(self.fc2(h)))), None

    def _check_inputs(self, scan: torch.Tensor, goal: torch.Tensor | None) -> None:
        if scan.dim() != 3 or scan.shape[1:] != (SCAN_CHANNELS, SCAN_SIZE):
            raise ValueError(
                f"scan must be (B, {SCAN_CHANNELS}, {SCAN_SIZE}), got {tuple(scan.shape)}"
            )
        if self.config.goal_conditioned != (goal is not None):
            need = "needs a" if self.config.goal_conditioned else "takes no"
            raise ValueError(f"the {self.config.name} network {need} goal input")

    def _fc1(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """fc1's output after its ReLU and dropout, from the scan as `scan_input` gives it."""
        channels, length = self.feature_shape
        weight, bias = self.fc1.weight, self.fc1.bias
        scan_weight = weight[:, : channels * length]
        if self._fast(scan):
            # Features come channels-last, (B, L*C): reorder fc1's columns to match instead of
            # transposing the (much larger) activations.
            feats = fast_features(self, scan)
            scan_weight = scan_weight.view(-1, channels, length).transpose(1, 2)
            scan_weight = scan_weight.reshape(-1, channels * length)
        else:
            feats = self.features(scan).flatten(1)
        h = torch.addmm(bias, feats, scan_weight.t())
        if goal_columns(self.config)[0]:
            h = torch.addmm(h, goal, weight[:, channels * length :].t())
        return self.dropout(F.relu(h))


def total_stride(config: ModelConfig) -> int:
    """Input positions per position of the last conv's output (4 baseline, 12 max pooling)."""
    stride = math.prod(s for _, _, s in CONVS[config.arch])
    pool = POOLS[config.arch]
    return stride * (pool[2] if pool else 1)


def goal_columns(config: ModelConfig) -> tuple[int, int, int]:
    """Goal inputs of fc1, fc2, fc3."""
    if not config.goal_conditioned or config.estimates_pose:  # the pose join: `PoseNet`
        return (0, 0, 0)
    return (GOAL_SIZE, 0, 0)
