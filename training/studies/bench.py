"""`marxbot-mj bench train`: training speed, and how much of the machine's matmul rate it uses.

For each network, times `fit.step.train_step` (the training loop's own step: forward, loss,
backward, Adam; the shuffled batch gather is left out) at our recipe's batch of 256 on random
in-memory data, and divides the achieved FLOP/s (`models.training_flops`: convs and linears,
forward and backward) by the float32 matrix-multiply FLOP/s measured in the same run. The
machine this was written on is a shared 2-core VM whose other tenants come and go, so both
rates are the best of several repeats, taken in turns; medians are reported beside them.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from marxbot_mj.bench import machine
from training.fit.config import RECIPES, TrainConfig
from training.fit.data import SplitData
from training.fit.step import adam, keep_freed_memory, loss_function, train_step, with_pose_loss
from training.net.build import build_model, training_flops
from training.net.config import NETWORKS
from training.net.scan_net import SCAN_CHANNELS, SCAN_SIZE

DEFAULT_NETWORKS = ("baseline", "maxpool+dropout")  # the paper's experiment 1 pair
BATCH_SIZE = RECIPES["ours"]["batch_size"]  # what training runs at by default (paper: 2**14)
MIN_SAMPLES = 65536  # timed samples per measurement, at least, whatever the batch


def matmul_rate(size: int = 2048, repeats: int = 8) -> list[float]:
    """FLOP/s of float32 (size x size) @ (size x size) on torch's threads, one per repeat."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    out = torch.empty(size, size)
    torch.mm(a, b, out=out)
    rates = []
    for _ in range(repeats):
        started = time.perf_counter()
        torch.mm(a, b, out=out)
        rates.append(2 * size**3 / (time.perf_counter() - started))
    return rates


def step_times(
    name: str, batch_size: int, steps: int, warmup: int, fast: bool = True
) -> list[float]:
    """Seconds per training step of network `name` (a key of config.NETWORKS)."""
    config = NETWORKS[name]
    generator = torch.Generator().manual_seed(0)
    n = 2 * batch_size  # a pool of samples to draw shuffled batches from, as an epoch does
    data = SplitData(
        scan=torch.rand(n, SCAN_SIZE, SCAN_CHANNELS, generator=generator),
        goal=torch.randn(n, 4, generator=generator) if config.goal_conditioned else None,
        target=0.3 * torch.rand(n, 2, generator=generator),
    )
    loss_fn = loss_function("mse")
    if config.estimates_pose:  # the station's pose after the command, as training has it
        data.target = torch.cat([data.target, torch.randn(n, 4, generator=generator)], 1)
        loss_fn = with_pose_loss(loss_fn, TrainConfig().pose_weight)
    model = build_model(config).train()
    model.use_fast_path = fast
    optimizer = adam(model, lr=1e-3)
    times: list[float] = []
    batches = data.batches(batch_size, generator)
    while len(times) < warmup + steps:
        try:
            scan, goal, target = next(batches)
        except StopIteration:
            batches = data.batches(batch_size, generator)
            continue
        started = time.perf_counter()
        train_step(model, optimizer, loss_fn, scan, goal, target)
        times.append(time.perf_counter() - started)
    return times[warmup:]


def bench_train(
    json_path: str | Path | None = None,
    *,
    networks: Sequence[str] = DEFAULT_NETWORKS,
    batch_size: int = BATCH_SIZE,
    steps: int = 6,
    warmup: int = 2,
    reference: bool = False,
    matmul_size: int = 2048,
    min_samples: int = MIN_SAMPLES,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Print a table and return (and write to `json_path`) the figures per network.

    Keys: one per network with `samples_per_s` and `flops_ratio` (and their medians, the FLOPs
    per sample, and with `reference` the same for the plain torch modules); and
    `matmul_flops_per_s`, `batch_size`, `threads`, `torch`.
    """
    unknown = [n for n in networks if n not in NETWORKS]
    if unknown:
        raise ValueError(f"unknown networks {unknown}; choose from {list(NETWORKS)}")
    steps = max(steps, -(-min_samples // batch_size))
    keep_freed_memory()
    matmul = matmul_rate(matmul_size)
    result: dict[str, Any] = {}
    for name in networks:
        flops = training_flops(NETWORKS[name])
        entry: dict[str, Any] = {"flops_per_sample": flops}
        for label, fast in (("", True), ("reference_", False)) if reference else (("", True),):
            times = step_times(name, batch_size, steps, warmup, fast=fast)
            matmul += matmul_rate(matmul_size)  # in turns, so both see the same neighbours
            entry[f"{label}samples_per_s"] = batch_size / min(times)
            entry[f"{label}median_samples_per_s"] = batch_size / statistics.median(times)
        result[name] = entry
    peak = max(matmul)
    for name in networks:
        entry = result[name]
        for label in ("", "reference_") if reference else ("",):
            entry[f"{label}flops_ratio"] = (
                entry[f"{label}samples_per_s"] * entry["flops_per_sample"] / peak
            )
    result.update(
        machine=machine(),
        matmul_flops_per_s=peak,
        median_matmul_flops_per_s=statistics.median(matmul),
        matmul_size=matmul_size,
        batch_size=batch_size,
        threads=torch.get_num_threads(),
        torch=torch.__version__,
    )
    log(format_table(result, networks, reference))
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(result, indent=2))
    return result


def format_table(result: dict[str, Any], networks: Sequence[str], reference: bool) -> str:
    peak, median = result["matmul_flops_per_s"] / 1e9, result["median_matmul_flops_per_s"] / 1e9
    lines = [
        f"float32 matmul {result['matmul_size']}^3: {peak:.0f} GFLOP/s (median {median:.0f}); "
        f"batch {result['batch_size']}, {result['threads']} threads",
        f"{'network':<20}{'MFLOP/sample':>13}{'samples/s':>11}{'(median)':>10}{'of matmul':>11}",
    ]
    for name in networks:
        e = result[name]
        for label, tag in (("", ""), ("reference_", " ref.")) if reference else (("", ""),):
            lines.append(
                f"{name + tag:<20}{e['flops_per_sample'] / 1e6:>13.2f}"
                f"{e[label + 'samples_per_s']:>11,.0f}{e[label + 'median_samples_per_s']:>10,.0f}"
                f"{e[label + 'flops_ratio']:>11.3f}"
            )
    return "\n".join(lines)
