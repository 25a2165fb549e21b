"""`marxbot-mj experiment NAME --ray ADDRESS`: a preset's independent stages as Ray tasks.

Datasets first (each one's runs in shards across the cluster, `marxbot_mj.runner.scale`), then
every training at once, one Ray task each, then every evaluation at once. Each task calls the
same stage function as `training.stages.experiment.run_experiment` with the same arguments, so
the numbers, and the report, are those of the sequential run with the same thread count (torch's
results depend on it; docs/SCALE.md). Finished stages are reused as there: datasets by config,
trainings by their checkpoint, evaluations by metrics.json.

Tasks read and write the driver's paths: on a cluster of several machines the output and data
folders must be on a file system that every node mounts at the same path.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from marxbot_mj.data.output import claim
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.scale import (
    ScaleError,
    check_task_cpus,
    cluster,
    generate_on_ray,
    largest_node_cpus,
)
from training.stages.experiment import (
    Timer,
    _complete,
    dataset_dir,
    evaluate_one,
    experiment_output,
    train_one,
)
from training.stages.presets import DEFAULT_DATA, Preset, Training


class _Stopwatch:
    """Times stages like `Timer.run` in a task, in memory; the driver records them."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    def run(self, stage: str, fn, *args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            self.times[stage] = time.perf_counter() - start


def _record(timer: Timer, times: dict[str, float]) -> None:
    """Add a task's stage times to the experiment's timings.json, as `Timer.run` would."""
    for stage, seconds in times.items():
        timer.times[stage] = round(timer.times.get(stage, 0.0) + seconds, 1)
    timer.path.write_text(json.dumps(timer.times, indent=2) + "\n")


def _visible(path: Path) -> None:
    if not path.exists():
        raise ScaleError(
            f"{path} is not visible on node {os.uname().nodename}: experiment --ray needs the "
            "--out and --data folders on a file system every node mounts at the same path"
        )


def _train_task(
    training: Training, preset: Preset, data: Path, out: Path, threads: int
) -> tuple[Path, dict[str, float]]:
    import torch

    _visible(data)
    torch.set_num_threads(threads)  # the sequential run's count gives the sequential numbers
    watch = _Stopwatch()
    return train_one(training, preset, data, out, watch), watch.times


def _evaluate_task(
    training: Training, preset: Preset, checkpoint: Path, out: Path, threads: int
) -> tuple[dict[str, Any], dict[str, float]]:
    import torch

    _visible(checkpoint)
    torch.set_num_threads(threads)
    watch = _Stopwatch()
    return evaluate_one(training, preset, checkpoint, out, watch, threads), watch.times


def _gather(ray, refs: dict[str, Any], what: str) -> Any:
    """Yield (name, result) of `refs` as each task finishes, failures named."""
    waiting = dict(refs)
    names = {ref: name for name, ref in refs.items()}
    while waiting:
        ready, _ = ray.wait(list(waiting.values()), num_returns=1)
        name = names[ready[0]]
        del waiting[name]
        try:
            yield name, ray.get(ready[0])
        except ray.exceptions.RayError as error:
            for ref in waiting.values():
                ray.cancel(ref, force=True)
            cause = getattr(error, "cause", None) or error
            if isinstance(cause, ScaleError):
                raise cause from None
            raise ScaleError(f"the Ray task {what} {name} failed: {cause}") from None


def run_experiment_on_ray(
    preset: Preset,
    out: Path,
    *,
    address: str | None,
    data_root: Path = DEFAULT_DATA,
    threads: int = 0,
    command: str | None = None,
) -> Path:
    """`run_experiment` with the trainings, then the evaluations, in parallel on the cluster at
    `address`; each task reserves `threads` CPUs and runs torch and the simulation on as many
    threads (0: this machine's core count, at most the largest node's). Returns the path of
    report.md."""
    out, data_root = Path(out), Path(data_root)
    # Tasks get absolute paths (a worker's folder is not ours); the report names the paths as
    # given, as the sequential run's does.
    root = out.absolute()
    with claim(out, experiment_output(preset)) as output:
        report = _on_ray(preset, out, root, address, data_root, threads, command)
        output.finish()
    return report


def _on_ray(preset, out, root, address, data_root, threads, command) -> Path:
    from marxbot_mj.plots import plot_dataset
    from training.stages.report import write_report

    timer = Timer(out / "timings.json")
    command = command or f"marxbot-mj experiment {preset.name} --ray {address}"
    by_name = {t.name: t for t in preset.trainings}
    with cluster(address) as ray:
        cpus = threads or min(os.cpu_count() or 1, largest_node_cpus(ray))
        check_task_cpus(ray, cpus)
        data: dict[str, Path] = {}
        for training in preset.trainings:
            config = GenerateConfig(training.episode, runs=preset.data_runs)
            path = dataset_dir(config, data_root)
            if not _complete(path):
                print(f"dataset {path.name}: generating {config.runs} expert runs on Ray")
                timer.run(f"generate {path.name}", generate_on_ray, config, path)
                plot_dataset(path)
            data[training.name] = path
        train = ray.remote(num_cpus=cpus, max_retries=0)(_train_task)
        refs = {
            name: train.remote(t, preset, data[name].absolute(), root / name / "train", cpus)
            for name, t in by_name.items()
        }
        checkpoints: dict[str, Path] = {}
        for name, (checkpoint, times) in _gather(ray, refs, "training"):
            print(f"== {preset.name}: {name} trained ==")
            checkpoints[name] = out / name / "train" / checkpoint.relative_to(root / name / "train")
            _record(timer, times)
        evaluate = ray.remote(num_cpus=cpus, max_retries=0)(_evaluate_task)
        refs = {
            name: evaluate.remote(
                t, preset, checkpoints[name].absolute(), root / name / "eval", cpus
            )
            for name, t in by_name.items()
        }
        metrics: dict[str, dict[str, Any]] = {}
        report = out / "report.md"
        for name, (result, times) in _gather(ray, refs, "evaluating"):
            print(f"== {preset.name}: {name} evaluated ==")
            metrics[name] = result
            _record(timer, times)
            results = [
                {
                    "training": t,
                    "data": data[t.name],
                    "checkpoint": checkpoints[t.name],
                    "closed_loop": metrics[t.name],
                }
                for t in preset.trainings
                if t.name in metrics
            ]
            report = write_report(preset, out, results, timer.times, command)
    return report
