"""Ours: a policy with memory. The scan-history network sees a run's last K scans (K: the config's
`history`; the current scan first, then the one before, ...; a run's first steps repeat its first
scan), the paper's conv stack (`trunk`: baseline or maxpool) run on each with shared weights, fc1
on all K scans' features (and the goal, goal-conditioned), then fc2 and fc3 as the paper's.

Input `scan` is (B*K, 4, 180): sample b's K scans are rows b*K .. b*K+K-1, newest first (what
`SplitData.batches` and `NetworkPolicy` hand it). Laid out so, the trunk (and its CPU path,
`training.net.cpu_conv`) and the on-line augmentation (`training.fit.augment`, each scan noised
afresh, as a scanner would) take the rows as they are, and the trunk's features of a scan are
the same function of that scan at every lag (shared weights: one trunk, K times the data).
Output (B, 2): left and right wheel rim speed (m/s).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from training.net.config import HistoryNetConfig, ModelConfig
from training.net.cpu_conv import fast_features
from training.net.scan_net import HIDDEN, ScanNet, goal_columns


def trunk_config(config: HistoryNetConfig) -> ModelConfig:
    """The config of the paper's network whose conv stack (and input handling) runs on each
    scan of the history."""
    return ModelConfig(
        config.trunk,
        dropout=config.dropout,
        goal_conditioned=config.goal_conditioned,
        scan_input=config.scan_input,
        colour_from=config.colour_from,
        repair_gaps=config.repair_gaps,
    )


class HistoryNet(ScanNet):
    """`ScanNet`'s BatchNorm and conv stack on each of the K scans (shared weights), fc1 on the
    K feature maps side by side (newest first) and the goal, fc2, fc3."""

    def __init__(self, config: HistoryNetConfig):
        if not isinstance(config, HistoryNetConfig):
            raise TypeError(f"a HistoryNet is built from a HistoryNetConfig, got {config!r}")
        super().__init__(trunk_config(config))
        self.config = config
        self.history = config.history
        channels, length = self.feature_shape
        self.fc1 = nn.Linear(self.history * channels * length + goal_columns(config)[0], HIDDEN[0])

    def _check_inputs(self, scan: torch.Tensor, goal: torch.Tensor | None) -> None:
        super()._check_inputs(scan, goal)
        if len(scan) % self.history:
            raise ValueError(
                f"the {self.config.name} network takes {self.history} scans per sample, "
                f"(B*{self.history}, 4, 180), got {len(scan)} scans"
            )
        if goal is not None and len(goal) * self.history != len(scan):
            raise ValueError(
                f"{len(scan)} scans are {len(scan) // self.history} samples of "
                f"{self.history}, but {len(goal)} goals were given"
            )

    def _fc1(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """fc1's output after its ReLU and dropout, from the (B*K, 4, 180) scans."""
        channels, length = self.feature_shape
        k, per = self.history, channels * length
        weight, bias = self.fc1.weight, self.fc1.bias
        scan_weight = weight[:, : k * per]
        if self._fast(scan):
            # Channels-last features, (B*K, L*C): reorder fc1's columns within each scan's block.
            feats = fast_features(self, scan)
            scan_weight = scan_weight.view(-1, k, channels, length).transpose(2, 3)
            scan_weight = scan_weight.reshape(-1, k * per)
        else:
            feats = self.features(scan).flatten(1)
        h = torch.addmm(bias, feats.reshape(-1, k * per), scan_weight.t())
        if goal_columns(self.config)[0]:
            h = torch.addmm(h, goal, weight[:, k * per :].t())
        return self.dropout(F.relu(h))
