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

from training.net.config import ModelConfig, architecture
from training.net.cpu_conv import fast_features, plan

SCAN_CHANNELS = 4  # R, G, B, distance (docs/PAPER.md, "Networks")
DISTANCE = 3  # the range channel
SCAN_SIZE = 180  # rays over 360°
GOAL_SIZE = 4  # x, y, cos yaw, sin yaw (ours; the original fed raw x, y, yaw)
OUTPUT_SIZE = 2  # left, right wheel speed, m/s
HIDDEN = (128, 128)  # fc1, fc2 widths (paper)
# goal_join "pose" (ours): fc2 -> the station's pose in the robot frame (x, y m, cos, sin of its
# heading); with the goal it gives the goal in the robot frame, and a control MLP (also the
# oracle's, training.studies.oracle, fitted on the true poses) maps both to the wheel speeds.
POSE_SIZE = 4
CONTROL_HIDDEN = (256, 256, 128)

# (out channels, kernel, stride) per conv; padding kernel // 2, circular (paper's table)
CONVS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "baseline": ((16, 5, 2), (32, 5, 2), (32, 5, 1)),
    "maxpool": ((32, 5, 2), (96, 5, 2), (96, 5, 1)),
}
# max pool after conv index i as (i, kernel, stride, circular padding) (paper's table)
POOLS: dict[str, tuple[int, int, int, int] | None] = {"baseline": None, "maxpool": (1, 3, 3, 1)}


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


class ScanNet(nn.Module):
    """BatchNorm1d(4) -> circular 1-D convs (+ max pool) -> fc 128 -> fc 128 -> fc 2; with
    goal_join "pose", fc 128 -> the station's pose (4) -> with the goal, robot_frame() (8) ->
    fc 256 -> fc 256 -> fc 128 -> fc 2."""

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
        if config.estimates_pose:
            self.pose = nn.Linear(HIDDEN[1], POSE_SIZE)
            sizes = (2 * POSE_SIZE, *CONTROL_HIDDEN)
            self.control = nn.ModuleList(
                nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
            )
        last = CONTROL_HIDDEN[-1] if config.estimates_pose else HIDDEN[1] + goal[2]
        self.fc3 = nn.Linear(last, OUTPUT_SIZE)
        self.dropout = nn.Dropout(config.dropout)
        # The CPU path; switch off to run the reference modules (the tests compare the two).
        self.use_fast_path = True
        self._plan = plan(CONVS[config.arch], self.pool, SCAN_SIZE)

    def scan_input(self, scan: torch.Tensor) -> torch.Tensor:
        """The scan as the convs see it: the range channel as given (m) or inverted (1/m, where
        1 mm at 20 cm moves the input 10x as much, relative to its spread, as in metres); with
        `colour_from`, the colours faded out for near hits."""
        config = self.config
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
        """Wheel speeds (B, 2), and for goal_join "pose" the station's pose in the robot frame
        that the network estimated from the scan (B, 4; None for the other networks). `turns`
        (B,; pose networks only): see `estimate`."""
        if scan.dim() != 3 or scan.shape[1:] != (SCAN_CHANNELS, SCAN_SIZE):
            raise ValueError(
                f"scan must be (B, {SCAN_CHANNELS}, {SCAN_SIZE}), got {tuple(scan.shape)}"
            )
        if self.config.goal_conditioned != (goal is not None):
            need = "needs a" if self.config.goal_conditioned else "takes no"
            raise ValueError(f"the {self.config.name} network {need} goal input")
        if self.config.estimates_pose:
            station = self.estimate(scan, turns)
            h = robot_frame(station, goal)
            for layer in self.control:
                h = F.relu(layer(h))
            return self.fc3(h), station
        if turns is not None:
            raise ValueError("turns need a network that estimates the station's pose")
        h = self._fc1(self.scan_input(scan), goal)
        return self.fc3(self.dropout(F.relu(self.fc2(h)))), None

    def estimate(self, scan: torch.Tensor, turns: torch.Tensor | None = None) -> torch.Tensor:
        """A pose network's estimate of the station's pose in the robot frame (B, 4). With
        `turns` (B,) it sees each scan turned that many rays (`roll_scans`) and turns its
        estimate back (training with --turn-scans). Without, in eval mode, it averages the
        estimates of `estimate_turns` copies of the scan turned evenly round. Their errors
        differ (the features shift by whole positions only every `total_stride` rays, and fc1
        weighs each bearing apart), so their mean is finer."""
        if not self.config.estimates_pose:
            raise ValueError(f"the {self.config.name} network estimates no station pose")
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


def build_model(config: ModelConfig) -> nn.Module:
    """The model of `config`'s architecture (`net.config.architecture`), untrained."""
    return architecture(config.arch).model_class()(config)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def forward_macs(config: ModelConfig) -> dict[str, int]:
    """Multiply-accumulates per sample of each conv and linear layer's forward pass."""
    macs: dict[str, int] = {}
    channels, length = SCAN_CHANNELS, SCAN_SIZE
    pool = POOLS[config.arch]
    for index, (out_channels, kernel, stride) in enumerate(CONVS[config.arch]):
        length = (length - 1) // stride + 1
        macs[f"conv{index + 1}"] = out_channels * channels * kernel * length
        channels = out_channels
        if pool and pool[0] == index:
            length = (length + 2 * pool[3] - pool[1]) // pool[2] + 1
    inputs = (channels * length, *HIDDEN)
    outputs = (*HIDDEN, OUTPUT_SIZE)
    for index in range(3):
        macs[f"fc{index + 1}"] = (inputs[index] + goal_columns(config)[index]) * outputs[index]
    if config.estimates_pose:
        macs["pose"] = HIDDEN[1] * POSE_SIZE
        sizes = (2 * POSE_SIZE, *CONTROL_HIDDEN)
        for index, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            macs[f"control{index + 1}"] = a * b
        macs["fc3"] = CONTROL_HIDDEN[-1] * OUTPUT_SIZE
    return macs


def goal_columns(config: ModelConfig) -> tuple[int, int, int]:
    """Goal inputs of fc1, fc2, fc3."""
    if not config.goal_conditioned or config.estimates_pose:  # the pose join: robot_frame()
        return (0, 0, 0)
    return (GOAL_SIZE, 0, 0)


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
