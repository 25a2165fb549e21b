"""The CPU path of the networks' convolution stack: oneDNN convolutions on channels-last views.

Channels-last (B, L, C) activations are (B, C, 1, L) NHWC tensors without a copy, the layout
oneDNN's direct convolution kernels take as they are: each layer is `aten.convolution` on the
circularly padded chunk (no im2col buffer, no reordering), its backward one
`aten.convolution_backward`. The backward is written out so that no autograd pad/slice copies
or zero-filled slice gradients are made (where the eager modules spend most of their time).
It computes what `ScanNet.features` does with the reference modules (tests/test_models.py
compares them). See docs/TRAINING.md, "Speed"."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import reduce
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

    @property
    def result_length(self) -> int:
        """Positions the layer hands on: its output's, pooled where it pools."""
        return self.out_length // self.pool[1] if self.pool else self.out_length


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
        if (
            left > length
            or right > length
            or (left + length + right - kernel) // stride != (out_length - 1)
        ):
            return None
        layers.append(_Layer(kernel, stride, length, out_length, left, right, pooling))
        length = layers[-1].result_length
    return tuple(layers)


def _padded(rows: int, layer: _Layer, channels: int, like: torch.Tensor) -> torch.Tensor:
    """An empty (rows, left + L + right, C) buffer for a layer's circularly padded input."""
    return like.new_empty(rows, layer.left + layer.in_length + layer.right, channels)


def _interior(padded: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """The unpadded positions of a `_padded` buffer, (B, L, C), a view."""
    return padded[:, layer.left : layer.left + layer.in_length]


def _wrap(padded: torch.Tensor, layer: _Layer) -> None:
    """Fill the pad positions of a buffer whose interior is written: the circular padding."""
    length, left, right = layer.in_length, layer.left, layer.right
    if left:  # the last `left` positions
        padded[:, :left] = padded[:, length : length + left]
    if right:  # the first `right` positions
        padded[:, left + length :] = padded[:, left : left + right]


def _fold(padded: torch.Tensor, layer: _Layer) -> torch.Tensor:
    """Adjoint of the padding, in place: (B, L_pad, C) -> (B, L, C), non-contiguous view."""
    length, left, right = layer.in_length, layer.left, layer.right
    # add_ on the views: `+=` on a slice would also copy the sum back onto itself.
    if left:  # the left pad was the last `left` positions
        padded[:, length : length + left].add_(padded[:, :left])
    if right:  # the right pad was the first `right` positions
        padded[:, left : left + right].add_(padded[:, left + length :])
    return _interior(padded, layer)


# Samples per pass through the conv stack. With the oneDNN convs, at batch 4096 on the Xeon
# (2026-12-18), 128 took 10 % longer and 512 2-3 % less; our recipe's batch is one chunk.
CHUNK = 256


def _nhwc(t: torch.Tensor) -> torch.Tensor:
    """(b, L, C) -> the same memory as a (b, C, 1, L) channels-last (NHWC) tensor."""
    return t.view(t.shape[0], 1, t.shape[1], t.shape[2]).permute(0, 3, 1, 2)


def _blc(t: torch.Tensor) -> torch.Tensor:
    """Inverse of `_nhwc`: (b, C, 1, L) -> (b, L, C), a view where `t` is channels-last."""
    return t.permute(0, 2, 3, 1).reshape(t.shape[0], t.shape[3], t.shape[1])


def _conv_args(layer: _Layer) -> tuple:
    """aten.convolution's arguments after (input, weight, bias): the stride; no padding (the
    input comes padded), dilation 1, not transposed, one group."""
    return [1, layer.stride], [0, 0], [1, 1], False, [0, 0], 1


def _conv_forward(padded, layer: _Layer, weight, bias, out, where=None) -> None:
    """ReLU(conv) (+ pool) of a padded chunk (b, L_pad, C) into `out` (b, L_next, C_out), and
    the pool's argmax (each window's first maximum, as the reference max_pool1d) into `where`."""
    conv = torch.convolution(_nhwc(padded), weight, bias, *_conv_args(layer))
    if layer.pool:
        # ReLU after the pool, on a third of the values: max(relu(a), ...) = relu(max(a, ...)).
        kernel, stride = [1, layer.pool[0]], [1, layer.pool[1]]
        pooled = conv.new_empty(out.shape[0], out.shape[1], out.shape[2])
        if where is None:
            where = pooled.new_empty(pooled.shape, dtype=torch.long)
        torch.ops.aten.max_pool2d_with_indices.out(
            conv, kernel, stride, [0, 0], [1, 1], False, out=_nhwc(pooled), indices=_nhwc(where)
        )
        conv = _nhwc(pooled)
    torch.clamp_min(_blc(conv), 0.0, out=out)


def _conv_backward(g, padded, layer: _Layer, weight, input_grad: bool):
    """The gradients of a conv (before its ReLU and pool) from g (b, L_out, C_out): its padded
    input's folded back (b, L, C; None unless `input_grad`), the weight's and the bias's."""
    mask = [input_grad, True, True]
    gin, gw, gb = torch.ops.aten.convolution_backward.default(
        _nhwc(g.contiguous()), _nhwc(padded), weight, [weight.shape[0]], *_conv_args(layer), mask
    )
    return (_fold(_blc(gin), layer) if input_grad else None), gw, gb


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

    Parameters come as conv weights (C_out, C_in, 1, K) and biases; returns (B, L_last*C_last).
    Works through the batch CHUNK samples at a time, forward and backward, so that temporaries
    stay in cache. Each layer writes its ReLU output straight into the next layer's padded
    input buffer, so no pad copies are made; where a backward follows, those buffers are kept
    for it (they hold the ReLU masks and the convs' inputs).
    """

    @staticmethod
    def forward(ctx, x, layers, chunk, *params):  # type: ignore[override]
        batch, n = x.shape[0], len(layers)
        keep = any(ctx.needs_input_grad)  # else only the last layer's output is needed
        channels = [params[2 * i].shape[1] for i in range(n)]
        out = x.new_empty(batch, layers[-1].result_length, params[-2].shape[0])
        inputs = [
            _padded(batch, layer, c, x) if keep else None
            for layer, c in zip(layers, channels, strict=True)
        ]
        wheres = [
            x.new_empty(batch, layer.result_length, params[2 * i].shape[0], dtype=torch.long)
            if keep and layer.pool
            else None
            for i, layer in enumerate(layers)
        ]

        def run(rows: slice) -> None:
            h = x[rows]
            bufs = [
                buf[rows] if buf is not None else _padded(len(h), layer, c, x)
                for buf, layer, c in zip(inputs, layers, channels, strict=True)
            ]
            _interior(bufs[0], layers[0]).copy_(h)
            _wrap(bufs[0], layers[0])
            for i, layer in enumerate(layers):
                target = _interior(bufs[i + 1], layers[i + 1]) if i + 1 < n else out[rows]
                where = wheres[i][rows] if wheres[i] is not None else None
                _conv_forward(bufs[i], layer, params[2 * i], params[2 * i + 1], target, where)
                if i + 1 < n:
                    _wrap(bufs[i + 1], layers[i + 1])

        _over_chunks(run, batch, chunk)
        ctx.layers, ctx.chunk = layers, chunk
        if keep:
            ctx.pooled = [where is not None for where in wheres]
            ctx.save_for_backward(out, *inputs, *[w for w in wheres if w is not None], *params[::2])
        return out.view(batch, -1)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        layers, n = ctx.layers, len(ctx.layers)
        saved = list(ctx.saved_tensors)
        out, inputs, rest = saved[0], saved[1 : n + 1], saved[n + 1 :]
        wheres = [rest.pop(0) if pooled else None for pooled in ctx.pooled]
        weights = rest
        # Each layer's ReLU output: the next layer's unpadded input, the last's the result.
        outs = [_interior(inputs[i + 1], layers[i + 1]) for i in range(n - 1)] + [out]
        grad = grad.reshape(out.shape)

        def run(rows: slice, gw: list, gb: list) -> None:
            g = grad[rows]
            for i in reversed(range(n)):
                layer = layers[i]
                g = torch.ops.aten.threshold_backward.default(g, outs[i][rows], 0.0)
                if layer.pool:  # the gradient reaches each window's (first) maximum
                    full = g.new_zeros(g.shape[0], layer.out_length, g.shape[2])
                    g = full.scatter_(1, wheres[i][rows], g)
                g, dw, db = _conv_backward(g, inputs[i][rows], layer, weights[i], i > 0)
                gw[i] = dw if gw[i] is None else gw[i].add_(dw)
                gb[i] = db if gb[i] is None else gb[i].add_(db)

        partial = _over_chunks(run, out.shape[0], ctx.chunk, lambda: ([None] * n, [None] * n))
        # Sum the workers' partial gradients in worker order: deterministic.
        gw = [reduce(torch.add, (p[0][i] for p in partial)) for i in range(n)]
        gb = [reduce(torch.add, (p[1][i] for p in partial)) for i in range(n)]
        grads = [t for pair in zip(gw, gb, strict=True) for t in pair]
        return (None, None, None, *grads)


def _batch_statistics(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and (biased) variance of (B, L, C) over batch and positions, from the
    sums and the C x C Gram matrix (single pass; the column reduction over (B*L, C) rows, as
    `mean(0)` or `var_mean` do it, took several times as long)."""
    count = x.shape[0] * x.shape[1]
    mean = x.view(x.shape[0], -1).sum(0).view(x.shape[1], -1).sum(0) / count
    flat = x.view(count, -1)
    var = torch.mm(flat.t(), flat).diagonal() / count - mean * mean
    return mean, var.clamp_min(0.0)


def fast_features(model: Any, scan: torch.Tensor) -> torch.Tensor:
    """`model.features(scan)` flattened channels-last, (B, L*C), by `_ConvStack`."""
    x = scan.transpose(1, 2).contiguous()  # (B, 180, 4); free when scan is a channels-last view
    norm = model.norm
    with torch.no_grad():
        if norm.training:
            mean, var = _batch_statistics(x)
            norm.num_batches_tracked.add_(1)
            momentum = norm.momentum
            if momentum is None:  # cumulative average, as nn.BatchNorm1d does
                momentum = 1.0 / float(norm.num_batches_tracked)
            count = x.shape[0] * x.shape[1]
            norm.running_mean.lerp_(mean, momentum)
            norm.running_var.lerp_(var * (count / max(count - 1, 1)), momentum)
        else:
            mean, var = norm.running_mean, norm.running_var
        rstd = torch.rsqrt(var + norm.eps)
    # The BatchNorm folds into conv1 (exact: conv is linear, the padding circular). With the
    # statistics as constants it is x * scale + shift on the raw scan, so no normalised copy is
    # made and conv1 needs no input gradient; autograd carries the folded weights' gradients
    # back to the BatchNorm's weight and bias.
    scale = norm.weight * rstd
    shift = norm.bias - mean * scale
    first = model.convs[0]
    params: list[torch.Tensor] = []
    for index, conv in enumerate(model.convs):
        weight, bias = conv.weight, conv.bias
        if index == 0:
            weight = first.weight * scale[None, :, None]
            bias = first.bias + first.weight.sum(2) @ shift
        params += [weight.unsqueeze(2), bias]
    return _ConvStack.apply(x, model._plan, CHUNK, *params)
