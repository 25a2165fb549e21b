"""Ours, after ACT (Zhao et al. 2023): the action-chunking network. One of the paper's networks
(`trunk`: baseline or maxpool) whose last layer predicts the next K wheel commands (K: the
config's `chunk`) from the current scan (and the goal, goal-conditioned): this step's first, then
the next steps' of the same run, as the expert gave them (`SplitData.command_targets`).

`forward_parts` (what the training loss and the validation see) gives all of them, (B, 2K),
command k at columns 2k, 2k+1. `forward` gives this step's command alone, (B, 2), so that what
reads the network as a memoryless controller (the offline metrics, the run report, the latency
tool) reads its first command; `commands` gives (B, K, 2). Driving, the policy blends the
overlapping chunks' predictions of each step (`training.stages.ensemble`).
"""

from __future__ import annotations

import torch
from torch import nn

from training.net.config import ChunkNetConfig, ModelConfig
from training.net.scan_net import HIDDEN, OUTPUT_SIZE, ScanNet, goal_columns


def trunk_config(config: ChunkNetConfig) -> ModelConfig:
    """The config of the paper's network whose layers (but the last) the chunking one has."""
    return ModelConfig(
        config.trunk,
        dropout=config.dropout,
        goal_conditioned=config.goal_conditioned,
        scan_input=config.scan_input,
        colour_from=config.colour_from,
        repair_gaps=config.repair_gaps,
    )


class ChunkNet(ScanNet):
    """`ScanNet` with fc3 widened to K commands (K * 2 outputs)."""

    def __init__(self, config: ChunkNetConfig):
        if not isinstance(config, ChunkNetConfig):
            raise TypeError(f"a ChunkNet is built from a ChunkNetConfig, got {config!r}")
        super().__init__(trunk_config(config))
        self.config = config
        self.chunk = config.chunk
        self.fc3 = nn.Linear(HIDDEN[1] + goal_columns(config)[2], OUTPUT_SIZE * self.chunk)

    def forward(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """This step's wheel speeds (B, 2), m/s: the chunk's first command."""
        return self.forward_parts(scan, goal)[0][:, :OUTPUT_SIZE]

    def commands(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """The chunk (B, K, 2): this step's command, then the next K - 1 steps'."""
        return self.forward_parts(scan, goal)[0].view(-1, self.chunk, OUTPUT_SIZE)
