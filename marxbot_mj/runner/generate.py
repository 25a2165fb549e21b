"""Expert rollouts into a dataset: seeded per run, in blocks on all cores, resumable."""

from __future__ import annotations

import json
import shutil
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from marxbot_mj.data import pending as pending_runs
from marxbot_mj.data.dataset import UNRECORDED_SIMULATION, split_assignment
from marxbot_mj.data.writer import DatasetWriter
from marxbot_mj.episode.runs import GenerateConfig, draw_run, draw_runs, run_ids, run_seed
from marxbot_mj.resources import free_memory
from marxbot_mj.runner.backend import Simulator
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.rollout import Policy
from marxbot_mj.world.scene import model_hash

if TYPE_CHECKING:
    from mujoco import MjModel

# What a run costs, measured: the poses, seeds and splits drawn up front (peak 430 bytes a run
# for 100 000 runs) and the dataset on disk (31 MB for 2000 Task 1 runs, docs/DATASET.md).
MEMORY_PER_RUN = 512
DISK_PER_RUN = 16_000


def check_resources(runs: int, out: Path) -> None:
    """Refuse, before anything is drawn or written, a run count this machine cannot hold."""
    gib = 2**30
    memory = runs * MEMORY_PER_RUN
    available = free_memory()
    if memory > available:
        raise ValueError(
            f"{runs:,} runs need about {memory / gib:,.1f} GiB of memory to set up; "
            f"{available / gib:,.1f} GiB are free: ask for fewer runs (--runs)"
        )
    existing = next(p for p in (out, *out.parents) if p.exists())
    free = shutil.disk_usage(existing).free
    if runs * DISK_PER_RUN > free:
        raise ValueError(
            f"{runs:,} runs make a dataset of about {runs * DISK_PER_RUN / gib:,.1f} GiB; "
            f"{existing} has {free / gib:,.1f} GiB free: free some space or ask for fewer runs"
        )


SLOTS = 1000  # runs simulated at once; the result does not depend on it (tested)
MIN_BLOCK_RUNS = 100  # completed runs written together, at least (each write costs ~0.1 s)


def make_runner(
    config: GenerateConfig, threads: int, slots: int = SLOTS, simulator: Simulator | None = None
) -> BatchRunner:
    if slots < 1:
        raise ValueError(f"slots must be a positive integer, got {slots}")
    return BatchRunner(config.episode, min(slots, config.runs), threads, simulator)


def versions() -> dict[str, str]:
    names = ("marxbot-mj", "mujoco", "dm-control", "numpy", "zarr")
    return {n: metadata.version(n) for n in names}


def dataset_attrs(
    config: GenerateConfig,
    model: MjModel,
    policy_name: str = "expert",
    simulation: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The attributes a dataset of `config` is stored with (its config names it for resuming),
    for the MuJoCo model `model` the runs are simulated in, on the backend `simulation`
    (`BatchRunner.record()`; None: the MuJoCo backend)."""
    return {
        "config": {**config.to_dict(), "policy": policy_name},
        "expert_parameters": config.episode.expert_parameters(),
        "versions": versions(),
        "model_hash": model_hash(model),
        "simulation": simulation or dict(UNRECORDED_SIMULATION),
    }


def generate(
    config: GenerateConfig,
    out: str | Path,
    *,
    threads: int = 0,
    slots: int = SLOTS,
    overwrite: bool = False,
    policy: Policy | None = None,
    policy_name: str = "expert",
    progress: bool = True,
    label: str | None = None,
    simulator: Simulator | None = None,
) -> dict[str, Any]:
    """Write the dataset to `out` (resuming a partial one) and return the summary.

    `policy` None drives with the expert; otherwise `policy_name` (e.g. a checkpoint's path and
    hash) is stored in the config, so a folder is never resumed with another policy.
    `simulator`: the backend and device (default: MuJoCo on the CPU), recorded in the dataset,
    which is never resumed on another.

    Runs finish out of order; they are written in run order, so a dataset interrupted at any
    point holds a prefix of complete runs, and running again resumes after it.
    """
    from tqdm import tqdm

    started = time.perf_counter()
    check_resources(config.runs, Path(out).absolute())
    episode = config.episode
    initial, goals = draw_runs(
        episode.task, config.initial_poses, config.seed, config.runs, config.goal,
        episode.start_radius, episode.station_scale,
    )  # fmt: skip
    splits = split_assignment(config.runs, config.seed)
    run_state = run_ids(config.seed, config.runs)
    runner = make_runner(config, threads, slots, simulator)
    attrs = dataset_attrs(config, runner.model, policy_name, runner.record())
    writer = DatasetWriter(out, attrs, overwrite=overwrite)
    done = writer.completed_runs
    saved_dir, digest = Path(out) / pending_runs.FOLDER, pending_runs.config_digest(attrs)
    if overwrite:
        pending_runs.clear(saved_dir)
    pending = pending_runs.load(saved_dir, done, digest)  # finished before an interruption
    bar = tqdm(
        total=config.runs,
        initial=done,
        unit="run",
        disable=not progress,
        desc=label or policy_name[:24],
    )
    ready: list[tuple[int, dict, dict]] = []
    # Assembling, compressing and writing blocks overlap the simulation, in run order.
    pool = ThreadPoolExecutor(max_workers=1)
    in_flight: list[Future] = []  # the block being written, if any

    def append(block: list[tuple[int, dict, dict]]) -> None:
        ids = np.array([run for run, _, _ in block])
        steps = {k: np.concatenate([s[k] for _, s, _ in block]) for k in block[0][1]}
        keys = ("length", "steps_to_goal", "reached", "final_pose")
        runs = {k: np.array([r[k] for _, _, r in block]) for k in keys}
        runs.update(
            seed=run_state[ids], initial_pose=initial[ids], goal_pose=goals[ids], split=splits[ids]
        )
        runs["steps_to_goal"] = runs["steps_to_goal"].astype(np.int32)
        writer.append(steps, runs)

    def write(final: bool = False) -> None:
        """Hand the ready runs to the writer thread whenever it is free, so blocks grow while it
        is busy and little is left to write at the end; `final` waits and writes everything."""
        if in_flight and (final or in_flight[0].done()):
            in_flight.pop().result()  # re-raises a failed write
        if ready and not in_flight and (final or len(ready) >= MIN_BLOCK_RUNS):
            in_flight.append(pool.submit(append, list(ready)))
            ready.clear()
        if final and in_flight:
            in_flight.pop().result()

    next_run, simulated = done, 0
    todo = np.array([run for run in range(done, config.runs) if run not in pending], dtype=int)
    bar.update(len(pending))

    def on_step(samples: int) -> None:
        bar.set_postfix_str(f"{samples:,} control steps", refresh=False)

    simulating = time.perf_counter()  # setup (models, poses, dataset folder) ends here
    runs_left = runner.run(
        initial[todo], goals[todo], policy, seed=config.seed, run_ids=todo, on_step=on_step
    )

    def take_ready() -> None:
        nonlocal next_run
        while next_run in pending:
            ready.append((next_run, *pending.pop(next_run)))
            next_run += 1

    simulating_done = False
    try:
        take_ready()
        for run, steps, result in runs_left:
            pending[run] = (steps, result)
            simulated += result["length"]
            bar.update(1)
            take_ready()
            write()
        simulating_done = True
    finally:  # on Ctrl-C or a crash too: keep every run that is complete
        runs_left.close()  # stops the simulation threads
        try:
            write(final=True)
        finally:
            pool.shutdown()
            bar.close()
            if pending:  # finished, but behind a run that did not: kept for the next time
                _keep_pending(saved_dir, pending, digest)
            if not simulating_done:  # the folder is free to resume, even in this process
                writer.close()
    pending_runs.clear(saved_dir)
    end = time.perf_counter()
    summary = summarize(out, end - started, end - simulating, simulated)
    writer.finish(summary)
    Path(out, "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _keep_pending(folder: Path, pending: dict, digest: str) -> None:
    try:
        kept = pending_runs.save(folder, pending, digest)
    except OSError as error:  # a full disk, say: they are simulated again next time
        print(f"{len(pending)} finished runs could not be saved ({error})", file=sys.stderr)
        return
    print(
        f"{kept} finished runs wait behind unfinished earlier ones: saved in {folder} for the "
        "next run of this command",
        file=sys.stderr,
    )


def summarize(
    out: str | Path, wall_seconds: float, simulating_seconds: float, simulated_steps: int
) -> dict[str, Any]:
    """The dataset's figures. `control_steps_per_s` counts the simulating time (every control
    step with its scan, expert and policy, and the writing), not the setup before it."""
    from marxbot_mj.data.dataset import Dataset

    ds = Dataset.open(out)
    reached = ds.runs["reached"]
    steps = ds.runs["steps_to_goal"][reached]
    contact = ds.steps(keys=["station_contact"])["station_contact"]
    touched = np.zeros(ds.num_runs, bool)
    np.logical_or.at(touched, ds.step_run_index(), contact)
    return {
        "runs": ds.num_runs,
        "samples": ds.num_steps,
        "samples_per_split": {
            name: int(
                np.sum(np.diff(np.concatenate([[0], ds.episode_ends]))[ds.runs["split"] == code])
            )
            for code, name in enumerate(("train", "validation", "test"))
        },
        "reached_fraction": float(reached.mean()),
        # The runs whose goal was never reached (the first 20), so a goal the expert cannot
        # reach is reported rather than counted in an average.
        "unreached_runs": np.flatnonzero(~reached)[:20].tolist(),
        "steps_to_goal": {
            "median": float(np.median(steps)) if len(steps) else None,
            "min": int(steps.min()) if len(steps) else None,
            "max": int(steps.max()) if len(steps) else None,
        },
        "station_contact_fraction": float(touched.mean()),
        "wall_seconds": round(wall_seconds, 2),
        "setup_seconds": round(wall_seconds - simulating_seconds, 2),
        "control_steps_per_s": round(simulated_steps / simulating_seconds, 1)
        if simulated_steps
        else None,
    }


def simulate_range(
    config: GenerateConfig,
    start: int,
    stop: int,
    *,
    threads: int = 0,
    slots: int = SLOTS,
    policy: Policy | None = None,
    simulator: Simulator | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], MjModel]:
    """Runs `start` .. `stop - 1` of `config` simulated on their own, as one block for
    `DatasetWriter.append` (step arrays, run arrays with `length`), and the model they ran in.

    Every run draws its start, goal and noise from its own streams, so the block holds the same
    arrays as `generate` writes for those runs: shards of a dataset can be simulated apart
    (`marxbot_mj.runner.scale`) and appended in run order.
    """
    if not 0 <= start < stop <= config.runs:
        raise ValueError(f"run range {start}..{stop} is not within the {config.runs} runs")
    if slots < 1:
        raise ValueError(f"slots must be a positive integer, got {slots}")
    episode = config.episode
    order = range(start, stop)
    poses = [
        draw_run(
            episode.task,
            config.initial_poses,
            config.seed,
            i,
            config.goal,
            episode.start_radius,
            episode.station_scale,
        )  # fmt: skip
        for i in order
    ]
    initial = np.array([p[0] for p in poses]).reshape(-1, 3)
    goals = np.array([p[1] for p in poses]).reshape(-1, 3)
    runner = BatchRunner(episode, min(slots, stop - start), threads, simulator)
    done: dict[int, tuple[dict, dict]] = {}
    runs_left = runner.run(initial, goals, policy, seed=config.seed, run_ids=np.arange(start, stop))
    try:
        for run, steps, result in runs_left:
            done[run] = (steps, result)
    finally:
        runs_left.close()
    steps = {k: np.concatenate([done[i][0][k] for i in order]) for k in done[start][0]}
    keys = ("length", "steps_to_goal", "reached", "final_pose")
    runs = {k: np.array([done[i][1][k] for i in order]) for k in keys}
    runs["steps_to_goal"] = runs["steps_to_goal"].astype(np.int32)
    runs.update(
        seed=np.array([run_seed(config.seed, i).generate_state(1, np.uint64)[0] for i in order]),
        initial_pose=initial,
        goal_pose=goals,
        split=split_assignment(config.runs, config.seed)[start:stop],
    )
    return steps, runs, runner.model
