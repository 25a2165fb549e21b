"""Scale-out on a Ray cluster: a dataset's runs simulated as shards on many nodes (docs/SCALE.md).

A shard is a contiguous range of runs, simulated by one Ray task with the threads it is given
(`generate.simulate_range`); the driver appends the shards to ONE dataset in run order through
`DatasetWriter`, as `generate` appends its blocks. Every run draws from its own seed streams, so
the dataset is bit-identical to the one `generate` makes on one machine; each shard also reports
its node's model hash and package versions, and one that differs from the driver's is refused
(other MuJoCo builds may step differently). Shards already committed are never redone: running
the same command again resumes after the last complete run, with or without Ray.

Ray is an optional dependency (the extra `ray`), imported only here and only when asked for.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from marxbot_mj.episode.runs import GenerateConfig

INSTALL_HINT = "pip install 'marxbot-mj[ray]'"
LOCAL = "local"
# Runs per shard when not given: enough shards for every task slot to take several (the last
# ones balance the load), at least MIN so a task's setup (~0.3 s) is paid over many runs, at most
# MAX so a shard's arrays (~80 kB a run) stay small in the object store and a lost one is cheap.
MIN_SHARD_RUNS, MAX_SHARD_RUNS, SHARDS_PER_SLOT = 50, 500, 4


class ScaleError(ValueError):
    """A cluster that cannot be used as asked; the message says what to do."""


def import_ray():
    """The ray module, or a ScaleError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise ScaleError(
            f"--ray needs Ray, which is not installed here: {INSTALL_HINT} "
            "(the same version on every node of the cluster)"
        ) from None
    return ray


def parse_address(address: str) -> tuple[str | None, int | None]:
    """(address for ray.init, CPUs of a local cluster): "local" or "local:N" start a local
    cluster (N CPUs; all cores without N); anything else is handed to Ray ("auto", "HOST:6379",
    "ray://HOST:10001")."""
    if address == LOCAL:
        return None, None
    if address.startswith(LOCAL + ":"):
        cpus = address.removeprefix(LOCAL + ":")
        if not cpus.isdigit() or int(cpus) < 1:
            raise ScaleError(f"--ray {address}: give local, or local:N with N CPUs, e.g. local:2")
        return None, int(cpus)
    if not address:
        raise ScaleError("--ray needs an address: local, auto, HOST:PORT or ray://HOST:10001")
    return address, None


@contextlib.contextmanager
def cluster(address: str | None) -> Iterator[Any]:
    """Connected to the cluster at `address` (see `parse_address`) for the block; None uses the
    connection this process already has. A local cluster started here is shut down after."""
    ray = import_ray()
    if address is None or ray.is_initialized():
        if not ray.is_initialized():
            raise ScaleError("no Ray cluster connected: give an address (--ray local, auto, ...)")
        yield ray
        return
    target, cpus = parse_address(address)
    options: dict[str, Any] = {"logging_level": logging.WARNING, "include_dashboard": False}
    if target is None:
        options["num_cpus"] = cpus
    try:
        ray.init(address=target, **options)
    except (ConnectionError, RuntimeError, ValueError) as error:
        raise ScaleError(
            f"could not connect to the Ray cluster at {address} ({error}); start one with "
            "`ray start --head` (then --ray auto) or use --ray local"
        ) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray) -> int:
    return int(ray.cluster_resources().get("CPU", 0))


def largest_node_cpus(ray) -> int:
    return int(max((n["Resources"].get("CPU", 0) for n in ray.nodes() if n["Alive"]), default=0))


def check_task_cpus(ray, cpus: int) -> None:
    """Refuse tasks no node can run (Ray would wait for such a node for ever)."""
    largest = largest_node_cpus(ray)
    if cpus > largest:
        raise ScaleError(
            f"each Ray task asks for {cpus} CPUs and the largest node of the cluster has "
            f"{largest}: give fewer --threads"
        )


def shard_ranges(first: int, runs: int, shard_runs: int) -> list[tuple[int, int]]:
    return [(a, min(a + shard_runs, runs)) for a in range(first, runs, shard_runs)]


def auto_shard_runs(runs: int, slots: int) -> int:
    return max(MIN_SHARD_RUNS, min(MAX_SHARD_RUNS, math.ceil(runs / (SHARDS_PER_SLOT * slots))))


def simulate_shard(config: GenerateConfig, start: int, stop: int, threads: int) -> dict[str, Any]:
    """A Ray task: runs start .. stop - 1, with what the driver checks them against."""
    from marxbot_mj.runner.generate import simulate_range, versions
    from marxbot_mj.world.scene import model_hash

    began = time.perf_counter()
    steps, runs, model = simulate_range(config, start, stop, threads=threads)
    return {
        "steps": steps,
        "runs": runs,
        "model_hash": model_hash(model),
        "versions": versions(),
        "node": socket.gethostname(),
        "seconds": time.perf_counter() - began,
    }


def generate_on_ray(
    config: GenerateConfig,
    out: str | Path,
    *,
    address: str | None = None,
    threads: int = 1,
    shard_runs: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """`generate.generate` with the runs simulated as Ray tasks on the cluster at `address`
    (None: the one this process is connected to), `threads` simulation threads (and CPUs
    reserved) per task; returns the summary, which says what ran where under "ray"."""
    from tqdm import tqdm

    from marxbot_mj.data.writer import DatasetWriter
    from marxbot_mj.runner.generate import check_resources, dataset_attrs, summarize
    from marxbot_mj.world.scene import build_model

    if threads < 1:
        raise ValueError(f"threads per Ray task must be >= 1, got {threads}")
    started = time.perf_counter()
    out = Path(out)
    check_resources(config.runs, out.absolute())
    # The driver's own model and versions: every shard's must match them.
    episode = config.episode
    model = build_model(
        episode.station, rangefinders=False, substeps=episode.substeps, variant=episode.variant
    )
    attrs = dataset_attrs(config, model)  # the shards run on the MuJoCo backend
    writer = DatasetWriter(out, attrs, overwrite=overwrite)
    done = writer.completed_runs
    with cluster(address) as ray:
        check_task_cpus(ray, threads)
        slots = max(1, cluster_cpus(ray) // threads)
        size = shard_runs or auto_shard_runs(config.runs - done, slots)
        if size < 1:
            raise ValueError(f"shard_runs must be a positive integer, got {size}")
        shards = shard_ranges(done, config.runs, size)
        task = ray.remote(num_cpus=threads, max_retries=2)(simulate_shard)
        bar = tqdm(total=config.runs, initial=done, unit="run", disable=not progress, desc="ray")
        simulating = time.perf_counter()
        nodes: set[str] = set()
        steps = 0
        queued = list(reversed(shards))
        running: dict[Any, tuple[int, int]] = {}
        finished: dict[int, dict[str, Any]] = {}
        next_start = done
        try:
            while queued or running:
                # Two shards per slot in flight: every slot busy, finished shards not piling up.
                while queued and len(running) < 2 * slots:
                    start, stop = queued.pop()
                    running[task.remote(config, start, stop, threads)] = (start, stop)
                ready, _ = ray.wait(list(running), num_returns=1)
                start, _ = running.pop(ready[0])
                finished[start] = _checked(ray, ready[0], attrs, start)
                while next_start in finished:  # append in run order
                    shard = finished.pop(next_start)
                    writer.append(shard["steps"], dict(shard["runs"]))
                    count = len(shard["runs"]["length"])
                    steps += len(shard["steps"]["scan_distance"])
                    nodes.add(shard["node"])
                    next_start += count
                    bar.update(count)
        except BaseException:  # on Ctrl-C or a failure: what was appended is committed
            writer.close()
            raise
        finally:  # stop the rest
            for ref in running:
                ray.cancel(ref, force=True)
            bar.close()
    end = time.perf_counter()
    summary = summarize(out, end - started, end - simulating, steps)
    summary["ray"] = {
        "shards": len(shards),
        "shard_runs": size,
        "threads_per_task": threads,
        "nodes": sorted(nodes),
        "resumed_after_runs": done,
    }
    writer.finish(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _checked(ray, ref, attrs: dict[str, Any], start: int) -> dict[str, Any]:
    """The shard's result, refused where its node simulated other physics or failed."""
    try:
        shard = ray.get(ref)
    except ray.exceptions.RayError as error:
        raise ScaleError(
            f"the Ray task simulating runs from {start} failed: {_cause(error)}. Every node "
            f"needs marxbot-mj and its dependencies installed ({INSTALL_HINT} or a runtime_env; "
            "docs/SCALE.md)"
        ) from None
    if shard["model_hash"] != attrs["model_hash"] or shard["versions"] != attrs["versions"]:
        raise ScaleError(
            f"node {shard['node']} simulates with other physics than this machine (model hash "
            f"{shard['model_hash'][:12]} vs {attrs['model_hash'][:12]}, versions "
            f"{shard['versions']} vs {attrs['versions']}): install the same marxbot-mj, mujoco "
            "and numpy on every node"
        )
    return shard


def _cause(error: BaseException) -> str:
    cause = getattr(error, "cause", None) or error
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}"
