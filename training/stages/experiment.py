"""`marxbot-mj experiment NAME`: datasets (cached), training, closed-loop evaluation, report.

Every stage is reused when already finished (datasets by config hash, shared between presets;
trainings and evaluations by folder), so a long preset can be completed over several sittings.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from marxbot_mj.data.dataset import VERSION as DATASET_VERSION
from marxbot_mj.data.dataset import Dataset, DatasetError
from marxbot_mj.data.output import OutputKind, claim
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from training.fit.config import TrainConfig
from training.stages.presets import DEFAULT_DATA, Preset, Training


def dataset_dir(config: GenerateConfig, root: Path) -> Path:
    """Cache folder named by the config's content and the dataset format: presets with the
    same data share it, and a dataset of an older format is never picked up."""
    episode = config.episode
    key = {
        **config.to_dict(),
        "expert_parameters": episode.expert_parameters(),
        "format_version": DATASET_VERSION,
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    return root / f"{episode.task}-{episode.station}-{config.runs}runs-seed{config.seed}-{digest}"


def _complete(path: Path) -> bool:
    try:
        return Dataset.open(path).complete
    except DatasetError:
        return False


class Timer:
    """Wall seconds per stage, kept in OUT/timings.json across sittings."""

    def __init__(self, path: Path):
        self.path = path
        self.times: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}

    def run(self, stage: str, fn, *args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            self.times[stage] = round(self.times.get(stage, 0.0) + time.perf_counter() - start, 1)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.times, indent=2) + "\n")


def prepare_data(config: GenerateConfig, root: Path, timer: Timer, threads: int) -> Path:
    from marxbot_mj.plots import plot_dataset

    path = dataset_dir(config, root)
    if not _complete(path):
        print(f"dataset {path.name}: generating {config.runs} expert runs")
        timer.run(f"generate {path.name}", generate, config, path, threads=threads)
        plot_dataset(path)
    return path


def train_one(training: Training, preset: Preset, data: Path, out: Path, timer: Timer) -> Path:
    """The training's checkpoint: trained on `data`, or by DAgger rounds from data like it."""
    from training.fit.train import train
    from training.stages.config import DaggerConfig
    from training.stages.dagger import run_dagger

    config = preset.train_config(training)
    if not training.dagger_rounds:
        if _trained(out, config):  # reused: no training time is added
            return train(config, data, out)
        return timer.run(f"train {training.name}", train, config, data, out)
    dagger = DaggerConfig(
        episode=training.episode,
        train=config,
        data_runs=preset.data_runs,
        rounds=training.dagger_rounds,
        eval_seed=preset.rounds_check_seed,
    )
    state = timer.run(
        f"dagger {training.name}", run_dagger, dagger, out.parent / "dagger", round_zero=data
    )
    return Path(state["rounds"][-1]["checkpoint"])


def _trained(out: Path, config) -> bool:
    """Whether `out` holds a finished training with this config (train() would only reuse it)."""
    from training.fit.run_folder import is_finished
    from training.net.checkpoint import CheckpointError, checkpoint_path, load_checkpoint

    if not checkpoint_path(out).exists():
        return False
    try:
        info = load_checkpoint(out).info
    except CheckpointError:
        return False
    try:  # compared as configs, so that a schema-1 record of the same settings counts
        same = TrainConfig.from_dict(info.get("train") or {}) == config
    except ValueError:
        same = False
    return same and is_finished(info, config)


def evaluate_one(
    training: Training, preset: Preset, checkpoint: Path, out: Path, timer: Timer, threads: int
) -> dict[str, Any]:
    from training.stages.config import EvaluateConfig
    from training.stages.evaluate import evaluate, network_digest

    metrics_file = out / "metrics.json"
    config = EvaluateConfig(
        runs=preset.eval_runs, seed=preset.eval_seed, demos=preset.demos, rerun=True
    )
    if metrics_file.exists():  # reused only if it evaluated this network so
        metrics = json.loads(metrics_file.read_text())
        old = metrics["config"]
        network = metrics.get("network", "old")
        if (old["runs"], old["seed"], network) == (
            config.runs,
            config.seed,
            network_digest(checkpoint),
        ):
            return metrics
        stale = out.with_name(f"{out.name}-{network}-{old['runs']}runs-seed{old['seed']}")
        while stale.exists():  # evaluated so before: keep both
            stale = stale.with_name(stale.name + "+")
        print(f"{out} evaluated another network or run set: kept as {stale}, evaluating afresh")
        out.rename(stale)
    return timer.run(
        f"evaluate {training.name}",
        evaluate,
        checkpoint,
        out,
        config,
        threads=threads,
        name=training.name,
    )


def run_experiment(
    preset: Preset,
    out: Path,
    *,
    data_root: Path = DEFAULT_DATA,
    threads: int = 0,
    command: str | None = None,
) -> Path:
    """Run every stage of `preset` into `out` and write `out/report.md`; returns its path."""
    with claim(out, experiment_output(preset)) as output:
        report = _run_stages(preset, out, data_root, threads, command)
        output.finish()
    return report


def experiment_output(preset: Preset) -> OutputKind:
    """What an experiment writes: a folder per training, its timings and its report."""
    names = tuple(t.name for t in preset.trainings)
    return OutputKind(
        "experiment", "experiment", (*names, "timings.json", "report.md", "figures"),
        resumable=True, legacy=lambda out: (out / "timings.json").is_file(),
    )  # fmt: skip


def _run_stages(
    preset: Preset, out: Path, data_root: Path, threads: int, command: str | None
) -> Path:
    from training.stages.report import write_report

    timer = Timer(out / "timings.json")
    results = []
    for training in preset.trainings:
        print(f"== {preset.name}: {training.name} ==")
        data_config = GenerateConfig(training.episode, runs=preset.data_runs)
        data = prepare_data(data_config, data_root, timer, threads)
        checkpoint = train_one(training, preset, data, out / training.name / "train", timer)
        metrics = evaluate_one(
            training, preset, checkpoint, out / training.name / "eval", timer, threads
        )
        results.append(
            {"training": training, "data": data, "checkpoint": checkpoint, "closed_loop": metrics}
        )
        report = write_report(
            preset, out, results, timer.times, command or f"marxbot-mj experiment {preset.name}"
        )  # after each: partial runs read
    return report
