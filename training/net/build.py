"""What a network costs: its parameters, multiply-accumulates and training FLOPs per sample, and
`build_model`, which makes the network a config names (`net.config.architecture`)."""

from __future__ import annotations

from torch import nn

from training.net.config import ModelConfig, architecture
from training.net.pose_net import CONTROL_HIDDEN, POSE_SIZE
from training.net.scan_net import (
    CONVS,
    HIDDEN,
    OUTPUT_SIZE,
    POOLS,
    SCAN_CHANNELS,
    SCAN_SIZE,
    goal_columns,
)


def build_model(config: ModelConfig) -> nn.Module:
    """The model of `config`'s architecture (`net.config.architecture`), untrained."""
    return architecture(config.arch).model_class()(config)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def forward_macs(config: ModelConfig) -> dict[str, int]:
    """Multiply-accumulates per sample of each conv and linear layer's forward pass."""
    macs: dict[str, int] = {}
    channels, length = SCAN_CHANNELS, SCAN_SIZE
    trunk = getattr(config, "trunk", config.arch)  # the history and chunking families' stack
    # The history network runs it on K scans, its fc1 on their features; the chunking one's
    # fc3 gives K commands.
    scans, commands = getattr(config, "history", 1), getattr(config, "chunk", 1)
    pool = POOLS[trunk]
    for index, (out_channels, kernel, stride) in enumerate(CONVS[trunk]):
        length = (length - 1) // stride + 1
        macs[f"conv{index + 1}"] = scans * out_channels * channels * kernel * length
        channels = out_channels
        if pool and pool[0] == index:
            length = (length + 2 * pool[3] - pool[1]) // pool[2] + 1
    inputs = (scans * channels * length, *HIDDEN)
    outputs = (*HIDDEN, OUTPUT_SIZE * commands)
    for index in range(3):
        macs[f"fc{index + 1}"] = (inputs[index] + goal_columns(config)[index]) * outputs[index]
    if config.estimates_pose:
        macs["pose"] = HIDDEN[1] * POSE_SIZE
        sizes = (2 * POSE_SIZE, *CONTROL_HIDDEN)
        for index, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            macs[f"control{index + 1}"] = a * b
        macs["fc3"] = CONTROL_HIDDEN[-1] * OUTPUT_SIZE
    return macs


def training_flops(config: ModelConfig) -> int:
    """FLOPs per sample of one training step's forward and backward (convs and linears only).

    Forward 2*MACs per layer; backward 2*MACs for the weight gradient of every layer and 2*MACs
    for the input gradient of every layer but the first conv (the scan needs no gradient; the
    input BatchNorm's scale and shift get theirs from conv1's weight gradient) and but fc1's
    goal columns (nor does the goal). Element-wise work (BatchNorm, ReLU,
    pooling, dropout, Adam) is left out: it is < 1 % of these.
    """
    macs = forward_macs(config)
    goal = goal_columns(config)[0] * HIDDEN[0]
    return 2 * sum(macs.values()) * 3 - 2 * macs["conv1"] - 2 * goal
