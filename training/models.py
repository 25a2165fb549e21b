"""The paper's networks: a 360° scan (and the goal, in Task 2) in, two wheel speeds (m/s) out.

Input `scan` is (B, 4, 180): channels R, G, B, distance (m); ray i at angle -pi + i*2pi/180 in the
robot frame, index 90 straight ahead. Input `goal` is (B, 4): x, y (m), cos yaw, sin yaw in the
station frame. Output (B, 2): left and right wheel rim speed (m/s).

Two forward paths compute the same function with the same parameters:

* the reference path: plain torch modules (`nn.Conv1d(padding_mode="circular")`, `F.pad` +
  `max_pool1d`), used on GPUs and kept as the definition the tests compare against;
* the CPU path (`_ConvStack` below): the conv stack as channels-last GEMMs with a hand-written
  backward, several times faster on CPU than the modules (docs/TRAINING.md, "Speed").
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

SCAN_CHANNELS = 4  # R, G, B, distance (REFERENCE.md, "Networks")
SCAN_SIZE = 180  # rays over 360°
GOAL_SIZE = 4  # x, y, cos yaw, sin yaw (ours; the original fed raw x, y, yaw)
OUTPUT_SIZE = 2  # left, right wheel speed, m/s
HIDDEN = (128, 128)  # fc1, fc2 widths (paper)
ARCHS = ("baseline", "maxpool")

# (out channels, kernel, stride) per conv; padding kernel // 2, circular (paper's table)
CONVS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "baseline": ((16, 5, 2), (32, 5, 2), (32, 5, 1)),
    "maxpool": ((32, 5, 2), (96, 5, 2), (96, 5, 1)),
}
# max pool after conv index i as (i, kernel, stride, circular padding) (paper's table)
POOLS: dict[str, tuple[int, int, int, int] | None] = {"baseline": None, "maxpool": (1, 3, 3, 1)}


@dataclass(frozen=True)
class ModelConfig:
    """Which of the paper's networks. Presets: `PRESETS` below."""

    arch: str = "baseline"
    dropout: float = 0.0  # paper: 0.5 after fc1 and fc2 in the "+ dropout" networks
    goal_conditioned: bool = False  # Task 2: the goal pose joins fc1's input

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"unknown arch {self.arch!r}; choose one of {ARCHS}")
        if not isinstance(self.dropout, int | float) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be a probability in [0, 1), got {self.dropout!r}")
        if not isinstance(self.goal_conditioned, bool):
            raise ValueError(f"goal_conditioned must be a bool, got {self.goal_conditioned!r}")

    @property
    def name(self) -> str:
        return (
            self.arch
            + ("+dropout" if self.dropout else "")
            + ("+goal" if self.goal_conditioned else "")
        )

    @property
    def total_stride(self) -> int:
        """Input positions per position of the last conv's output (4 baseline, 12 max pooling)."""
        stride = math.prod(s for _, _, s in CONVS[self.arch])
        pool = POOLS[self.arch]
        return stride * (pool[2] if pool else 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        return cls(**data)


PRESETS = {
    "baseline": ModelConfig("baseline"),
    "baseline+dropout": ModelConfig("baseline", dropout=0.5),
    "maxpool": ModelConfig("maxpool"),
    "maxpool+dropout": ModelConfig("maxpool", dropout=0.5),
    "task2": ModelConfig("maxpool", dropout=0.5, goal_conditioned=True),
}


class ScanNet(nn.Module):
    """BatchNorm1d(4) -> circular 1-D convs (+ max pool) -> fc 128 -> fc 128 -> fc 2."""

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
        goal = GOAL_SIZE if config.goal_conditioned else 0
        self.fc1 = nn.Linear(channels * length + goal, HIDDEN[0])
        self.fc2 = nn.Linear(HIDDEN[0], HIDDEN[1])
        self.fc3 = nn.Linear(HIDDEN[1], OUTPUT_SIZE)
        self.dropout = nn.Dropout(config.dropout)
        # The CPU path; switch off to run the reference modules (the tests compare the two).
        self.use_fast_path = True
        self._plan = _plan(CONVS[config.arch], self.pool)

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
            and scan.dtype == torch.float32
            and not scan.requires_grad
            and self._plan is not None
            and self.norm.track_running_stats
        )

    def forward(self, scan: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        if scan.dim() != 3 or scan.shape[1:] != (SCAN_CHANNELS, SCAN_SIZE):
            raise ValueError(
                f"scan must be (B, {SCAN_CHANNELS}, {SCAN_SIZE}), got {tuple(scan.shape)}"
            )
        if self.config.goal_conditioned != (goal is not None):
            need = "needs a" if self.config.goal_conditioned else "takes no"
            raise ValueError(f"the {self.config.name} network {need} goal input")
        channels, length = self.feature_shape
        weight, bias = self.fc1.weight, self.fc1.bias
        scan_weight = weight[:, : channels * length]
        if self._fast(scan):
            # Features come channels-last, (B, L*C): reorder fc1's columns to match instead of
            # transposing the (much larger) activations.
            feats = _fast_features(self, scan)
            scan_weight = scan_weight.view(-1, channels, length).transpose(1, 2)
            scan_weight = scan_weight.reshape(-1, channels * length)
        else:
            feats = self.features(scan).flatten(1)
        h = torch.addmm(bias, feats, scan_weight.t())
        if goal is not None:
            h = torch.addmm(h, goal, weight[:, channels * length :].t())
        h = self.dropout(F.relu(h))
        h = self.dropout(F.relu(self.fc2(h)))
        return self.fc3(h)


def build_model(config: ModelConfig) -> ScanNet:
    return ScanNet(config)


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
    sizes = (
        channels * length + (GOAL_SIZE if config.goal_conditioned else 0),
        *HIDDEN,
        OUTPUT_SIZE,
    )
    for index in range(3):
        macs[f"fc{index + 1}"] = sizes[index] * sizes[index + 1]
    return macs


def training_flops(config: ModelConfig) -> int:
    """FLOPs per sample of one training step's forward and backward (convs and linears only).

    Forward 2*MACs per layer; backward 2*MACs for the weight gradient of every layer and 2*MACs
    for the input gradient of every layer but the first conv (the scan needs no gradient; the
    input BatchNorm's scale and shift get theirs from conv1's weight gradient) and but fc1's
    goal columns (nor does the goal). Element-wise work (BatchNorm, ReLU, pooling, dropout,
    Adam) is left out: it is < 1 % of these.
    """
    macs = forward_macs(config)
    goal = GOAL_SIZE * HIDDEN[0] if config.goal_conditioned else 0
    return 2 * sum(macs.values()) * 3 - 2 * macs["conv1"] - 2 * goal


# --- the CPU path -------------------------------------------------------------------------------
# Channels-last (B, L, C) activations: a conv window of K positions is K*C contiguous floats, so
# im2col is one strided copy and each conv one GEMM (B*L_out, K*C) @ (K*C, C_out). The backward
# is written out so that no autograd pad/slice copies or zero-filled slice gradients are made
# (where the eager modules spend most of their time). See docs/TRAINING.md, "Speed".


@dataclass(frozen=True)
class _Layer:
    kernel: int
    stride: int
    in_length: int
    out_length: int
    left: int  # circular padding so that output row j's window starts at padded index stride*j
    right: int
    pool: tuple[int, int] | None  # (kernel, stride) over consecutive output rows, or None


def _plan(
    convs: tuple[tuple[int, int, int], ...], pool: tuple[int, int, int, int] | None
) -> tuple[_Layer, ...] | None:
    """Layer geometry for `_ConvStack`, or None where it does not apply (then: reference path)."""
    layers, length = [], SCAN_SIZE
    for index, (_, kernel, stride) in enumerate(convs):
        out_length = (length - 1) // stride + 1
        shift, pooling = 0, None
        if pool and pool[0] == index:
            _, pk, ps, pp = pool
            if pk != ps or out_length % ps:
                return None
            # Row j holds output position j - pp: each pool window is then ps consecutive rows,
            # so the circular pad before the pool costs nothing.
            shift, pooling = pp, (pk, ps)
        left = kernel // 2 + stride * shift
        right = max(0, stride * (out_length - 1) + kernel - left - length)
        if left > length or right > length:
            return None
        layers.append(_Layer(kernel, stride, length, out_length, left, right, pooling))
        length = out_length // pooling[1] if pooling else out_length
    return tuple(layers)


def _im2col(h: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """(B, L, C) -> (B * L_out, K * C): the circularly padded windows, one strided copy.

    (Copying the non-wrapping windows straight from `h` and gathering the rest, to skip the
    padded copy, measured slower: the gathers cost more than the pad.)
    """
    batch, length, channels = h.shape
    parts = [h[:, length - layer.left :]] if layer.left else []
    parts.append(h)
    if layer.right:
        parts.append(h[:, : layer.right])
    padded = torch.cat(parts, 1)
    cols = padded.as_strided(
        (batch, layer.out_length, layer.kernel * channels),
        (padded.shape[1] * channels, layer.stride * channels, 1),
    )
    return cols.contiguous().view(batch * layer.out_length, layer.kernel * channels)


def _col2im(gcols: torch.Tensor, layer: _Layer, batch: int, channels: int) -> torch.Tensor:
    """Adjoint of `_im2col`: (B * L_out, K * C) -> (B, L, C), non-contiguous view."""
    g = gcols.view(batch, layer.out_length, layer.kernel, channels)
    length, left, right, s = layer.in_length, layer.left, layer.right, layer.stride
    padded = gcols.new_empty(batch, left + length + right, channels)
    end = s * (layer.out_length - 1) + 1
    # Taps 0..s-1 together cover padded rows [0, s * L_out) once each: assign, no zero fill.
    for k in range(s):
        padded[:, k : k + end : s] = g[:, :, k]
    padded[:, s * layer.out_length :].zero_()
    for k in range(s, layer.kernel):
        padded[:, k : k + end : s] += g[:, :, k]
    if left:  # the left pad was the last `left` positions
        padded[:, length : length + left] += padded[:, :left]
    if right:  # the right pad was the first `right` positions
        padded[:, left : left + right] += padded[:, left + length :]
    return padded[:, left : left + length]


CHUNK = 256  # samples per pass through the conv stack (measured best: 128-256 on 2 cores)


def _conv_forward(h, layer: _Layer, weight, bias, out, pooled=None, where=None) -> None:
    """ReLU(conv) (+ pool) on a chunk into `out` (b, L_out, C_out), or into `pooled`/`where`."""
    conv = torch.addmm(bias, _im2col(h, layer), weight, out=out.view(-1, out.shape[2]))
    if not layer.pool:
        conv.relu_()
    else:
        # ReLU after the pool, on a third of the values: max(relu(a), ...) = relu(max(a, ...)).
        # (b, L, C) is (b, C, 1, L) channels-last: torch's vectorised NHWC max pool, whose ties
        # go to the first maximum, as in the reference max_pool1d.
        def nhwc(t: torch.Tensor) -> torch.Tensor:
            return t.view(t.shape[0], 1, t.shape[1], t.shape[2]).permute(0, 3, 1, 2)

        kernel, stride = [1, layer.pool[0]], [1, layer.pool[1]]
        torch.ops.aten.max_pool2d_with_indices.out(
            nhwc(out), kernel, stride, [0, 0], [1, 1], False, out=nhwc(pooled), indices=nhwc(where)
        )
        pooled.relu_()


def _over_chunks(run, batch: int, chunk: int, accumulators=None) -> list:
    """Call `run(rows, *acc)` for each chunk of the batch, on all of torch's threads.

    Each worker thread takes every k-th chunk and runs single-threaded ops (they release the
    GIL), so no op waits at a barrier for a core that another process holds, as 2-thread ops do
    on a busy machine. (torch's thread count, process-wide, is 1 while they run.) Returns each
    worker's accumulators, in worker order.
    """
    threads = torch.get_num_threads()
    starts = range(0, batch, chunk)
    workers = min(threads, len(starts))
    make = accumulators or tuple
    inference = torch.is_inference_mode_enabled()

    def work(first: int) -> Any:
        acc = make()
        # Grad and inference modes are per thread: carry the caller's over.
        with torch.inference_mode() if inference else torch.no_grad():
            for start in starts[first::workers]:
                run(slice(start, start + chunk), *acc)
        return acc

    if workers <= 1:
        return [work(0)]
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(work, range(workers)))
    finally:
        torch.set_num_threads(threads)


class _ConvStack(torch.autograd.Function):
    """ReLU(conv) layers (one followed by a max pool) on a (B, L, C) input that needs no grad.

    Parameters come as GEMM matrices W (K*C_in, C_out) and biases; returns (B, L_last*C_last).
    Works through the batch CHUNK samples at a time, forward and backward, so that im2col
    buffers and gradient temporaries stay in cache; saves each layer's (pooled) ReLU output and
    recomputes the im2col buffers in the backward pass rather than storing them.
    """

    @staticmethod
    def forward(ctx, x, layers, chunk, *params):  # type: ignore[override]
        batch = x.shape[0]
        outs, wheres = [], []  # per layer: the layer's output (pooled if pooling), pool argmax
        for index, layer in enumerate(layers):
            channels = params[2 * index].shape[1]
            length = layer.out_length // layer.pool[1] if layer.pool else layer.out_length
            outs.append(x.new_empty(batch, length, channels))
            wheres.append(
                x.new_empty(batch, length, channels, dtype=torch.long) if layer.pool else None
            )

        def run(rows: slice) -> None:
            h = x[rows]
            for index, layer in enumerate(layers):
                weight, bias = params[2 * index], params[2 * index + 1]
                if layer.pool:
                    buffer = x.new_empty(h.shape[0], layer.out_length, weight.shape[1])
                    _conv_forward(
                        h, layer, weight, bias, buffer, outs[index][rows], wheres[index][rows]
                    )
                else:
                    _conv_forward(h, layer, weight, bias, outs[index][rows])
                h = outs[index][rows]

        _over_chunks(run, batch, chunk)
        ctx.layers, ctx.chunk = layers, chunk
        ctx.pooled = [where is not None for where in wheres]
        ctx.save_for_backward(x, *outs, *[w for w in wheres if w is not None], *params[::2])
        return outs[-1].view(batch, -1)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        layers, n = ctx.layers, len(ctx.layers)
        saved = ctx.saved_tensors
        x, outs, rest = saved[0], saved[1 : n + 1], list(saved[n + 1 :])
        wheres = [rest.pop(0) if pooled else None for pooled in ctx.pooled]
        weights = rest
        batch = x.shape[0]
        grad = grad.reshape(outs[-1].shape)

        def run(rows: slice, gw: list[torch.Tensor], gb: list[torch.Tensor]) -> None:
            g = grad[rows]
            for index in reversed(range(n)):
                layer, out = layers[index], outs[index][rows]
                g = torch.ops.aten.threshold_backward(g, out, 0.0)
                if layer.pool:  # the gradient reaches each window's (first) maximum
                    full = g.new_zeros(g.shape[0], layer.out_length, g.shape[2])
                    g = full.scatter_(1, wheres[index][rows], g)
                g = g.reshape(-1, g.shape[-1])
                h = x[rows] if index == 0 else outs[index - 1][rows]
                gw[index].addmm_(_im2col(h, layer).t(), g)
                gb[index] += g.sum(0)
                if index > 0:
                    gcols = torch.mm(g, weights_t[index])
                    g = _col2im(gcols, layer, h.shape[0], h.shape[2])

        weights_t = [w.t().contiguous() for w in weights]
        partial = _over_chunks(
            run,
            batch,
            ctx.chunk,
            lambda: (
                [torch.zeros_like(w) for w in weights],
                [w.new_zeros(w.shape[1]) for w in weights],
            ),
        )
        # Sum the workers' partial gradients in worker order: deterministic.
        gw = [sum(p[0][i] for p in partial) for i in range(n)]
        gb = [sum(p[1][i] for p in partial) for i in range(n)]
        grads = [t for pair in zip(gw, gb, strict=True) for t in pair]
        return (None, None, None, *grads)


def _fast_features(model: ScanNet, scan: torch.Tensor) -> torch.Tensor:
    """`model.features(scan)` flattened channels-last, (B, L*C), by `_ConvStack`."""
    x = scan.transpose(1, 2).contiguous()  # (B, 180, 4); free when scan is a channels-last view
    norm = model.norm
    with torch.no_grad():
        flat = x.view(-1, SCAN_CHANNELS)
        if norm.training:
            # Two-pass batch statistics; the sum of squares as a 4x4 Gram matrix, a single GEMM
            # pass (var_mean's column reduction took 3x as long).
            mean = flat.mean(0)
            centred = flat - mean
            count = flat.shape[0]
            var = torch.mm(centred.t(), centred).diagonal() / count
            norm.num_batches_tracked.add_(1)
            momentum = norm.momentum
            if momentum is None:  # cumulative average, as nn.BatchNorm1d does
                momentum = 1.0 / float(norm.num_batches_tracked)
            norm.running_mean.lerp_(mean, momentum)
            norm.running_var.lerp_(var * (count / max(count - 1, 1)), momentum)
        else:
            mean, var = norm.running_mean, norm.running_var
            centred = flat - mean
        xhat = centred.mul_(torch.rsqrt(var + norm.eps)).view_as(x)
    # BatchNorm's scale and shift fold into conv1 (exact: conv is linear, the padding circular),
    # so conv1 needs no input gradient; autograd carries the folded weights' gradients back.
    first = model.convs[0]
    params: list[torch.Tensor] = []
    for index, conv in enumerate(model.convs):
        weight, bias = conv.weight, conv.bias
        if index == 0:
            weight = first.weight * norm.weight[None, :, None]
            bias = first.bias + first.weight.sum(2) @ norm.bias
        params += [weight.permute(2, 1, 0).reshape(-1, weight.shape[0]), bias]
    return _ConvStack.apply(xhat, model._plan, CHUNK, *params)
