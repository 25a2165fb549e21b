"""The CPU path of the networks' convolution stack: channels-last GEMMs, hand-written backward.

Channels-last (B, L, C) activations: a conv window of K positions is K*C contiguous floats, so
im2col is one strided copy and each conv one GEMM (B*L_out, K*C) @ (K*C, C_out). A stride-1
conv skips im2col: with the padded batch flattened to rows, tap k's inputs are the rows shifted
by k, a plain matrix view, so the conv is K GEMMs (B*L_pad, C) @ (C, C_out) summed in place
(the K-fold im2col buffer was most of the baseline's memory traffic). The backward is written
out so that no autograd pad/slice copies or zero-filled slice gradients are made (where the
eager modules spend most of their time). It computes what `ScanNet.features` does
with the reference modules (tests/test_models.py compares them). See docs/TRAINING.md, "Speed".
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import torch


@dataclass(frozen=True)
class _Layer:
    kernel: int
    stride: int
    in_length: int
    out_length: int
    left: int  # circular padding so that output row j's window starts at padded index stride*j
    right: int
    pool: tuple[int, int] | None  # (kernel, stride) over consecutive output rows, or None


def plan(
    convs: tuple[tuple[int, int, int], ...], pool: tuple[int, int, int, int] | None, length: int
) -> tuple[_Layer, ...] | None:
    """Layer geometry for `_ConvStack` on inputs of `length` positions, or None where it does not
    apply (then: the reference path)."""
    layers = []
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


def _pad(h: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """(B, L, C) -> (B, left + L + right, C), circularly padded."""
    length = h.shape[1]
    parts = [h[:, length - layer.left :]] if layer.left else []
    parts.append(h)
    if layer.right:
        parts.append(h[:, : layer.right])
    return torch.cat(parts, 1)


def _shifted(layer: _Layer) -> bool:
    """Whether the layer runs as K shifted GEMMs rather than one GEMM on an im2col buffer."""
    return layer.stride == 1 and layer.pool is None


def _shifted_rows(padded: torch.Tensor, layer: _Layer) -> tuple[torch.Tensor, int]:
    """The padded batch as rows (B * L_pad, C), and how many rows each tap's GEMM covers: row r
    of tap k's view is padded row r + k, so output row r (sample r // L_pad, position
    r % L_pad) is right wherever that position is < L_out; the other rows are never read."""
    rows = padded.view(-1, padded.shape[2])
    return rows, rows.shape[0] - (layer.kernel - 1)


def _im2col(h: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """(B, L, C) -> (B * L_out, K * C): the circularly padded windows, one strided copy.

    (Copying the non-wrapping windows straight from `h` and gathering the rest, to skip the
    padded copy, measured slower: the gathers cost more than the pad.)
    """
    batch, length, channels = h.shape
    padded = _pad(h, layer)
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
    return _fold(padded, layer)


def _fold(padded: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """Adjoint of `_pad`, in place: (B, L_pad, C) -> (B, L, C), non-contiguous view."""
    length, left, right = layer.in_length, layer.left, layer.right
    if left:  # the left pad was the last `left` positions
        padded[:, length : length + left] += padded[:, :left]
    if right:  # the right pad was the first `right` positions
        padded[:, left : left + right] += padded[:, left + length :]
    return padded[:, left : left + length]


CHUNK = 256  # samples per pass through the conv stack (measured best: 128-256 on 2 cores)


def _conv_forward(h, layer: _Layer, weight, bias, out, pooled=None, where=None) -> None:
    """ReLU(conv) (+ pool) on a chunk into `out` (b, L_out, C_out), or into `pooled`/`where`."""
    if _shifted(layer):
        rows, n = _shifted_rows(_pad(h, layer), layer)
        channels = rows.shape[1]
        conv = rows.new_empty(rows.shape[0], weight.shape[1])
        torch.addmm(bias, rows[:n], weight[:channels], out=conv[:n])
        for k in range(1, layer.kernel):
            conv[:n].addmm_(rows[k : k + n], weight[k * channels : (k + 1) * channels])
        per_sample = conv.view(h.shape[0], -1, conv.shape[1])
        torch.clamp_min(per_sample[:, : layer.out_length], 0.0, out=out)
        return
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
                h = x[rows] if index == 0 else outs[index - 1][rows]
                if _shifted(layer):
                    g = _shifted_backward(g, h, layer, weights[index], gw[index], gb[index], index)
                    continue
                g = g.reshape(-1, g.shape[-1])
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


def _shifted_backward(g, h, layer: _Layer, weight, gw, gb, index: int):
    """`_ConvStack.backward` through a shifted layer: g (b, L_out, C_out) past the ReLU, h its
    input; adds to the gradients `gw`, `gb`; returns h's gradient (b, L, C), or None for
    the first layer (its input needs none)."""
    batch, channels = h.shape[0], h.shape[2]
    rows, n = _shifted_rows(_pad(h, layer), layer)
    # Zero where no output position is, so the taps' GEMMs can run over all n rows.
    g_rows = g.new_empty(batch, rows.shape[0] // batch, g.shape[2])
    g_rows[:, : layer.out_length] = g
    g_rows[:, layer.out_length :].zero_()
    g_rows = g_rows.view(-1, g.shape[2])[:n]
    for k in range(layer.kernel):
        gw[k * channels : (k + 1) * channels].addmm_(rows[k : k + n].t(), g_rows)
    gb += g.sum((0, 1))
    if index == 0:
        return None
    g_padded = rows.new_zeros(rows.shape)
    for k in range(layer.kernel):
        g_padded[k : k + n].addmm_(g_rows, weight[k * channels : (k + 1) * channels].t())
    return _fold(g_padded.view(batch, -1, channels), layer)


def fast_features(model: Any, scan: torch.Tensor) -> torch.Tensor:
    """`model.features(scan)` flattened channels-last, (B, L*C), by `_ConvStack`."""
    x = scan.transpose(1, 2).contiguous()  # (B, 180, 4); free when scan is a channels-last view
    norm = model.norm
    with torch.no_grad():
        flat = x.view(-1, x.shape[-1])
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
