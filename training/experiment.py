"""`marxbot-mj experiment NAME`: datasets (cached), training, closed-loop evaluation, report.

Every stage is reused when already finished (datasets by config hash, shared between presets;
trainings and evaluations by folder), so a long preset can be completed over several sittings.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from marxbot_mj.dataset import VERSION as DATASET_VERSION
from marxbot_mj.dataset import Dataset, DatasetError
from marxbot_mj.generate import GenerateConfig, generate
from training.argtypes import non_negative_int, positive_int
from training.experiments import PRESETS, Preset, Training, get_preset

DEFAULT_OUT = Path("logs/experiments")
DEFAULT_DATA = Path("logs/datasets")


def dataset_dir(config: GenerateConfig, root: Path) -> Path:
    """Cache folder named by the config's content and the dataset format: presets with the
    same data share it, and a dataset of an older format is never picked up."""
    key = {**config.to_dict(), "format_version": DATASET_VERSION}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    return root / f"{config.task}-{config.station}-{config.runs}runs-seed{config.seed}-{digest}"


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
    from training.models import ModelConfig
    from training.train import TrainConfig, train

    model = ModelConfig(
        training.arch, dropout=training.dropout, goal_conditioned=training.goal_conditioned
    )
    config = TrainConfig(
        model=model, loss=training.loss, max_epochs=preset.max_epochs, patience=preset.patience
    )
    return timer.run(f"train {training.name}", train, config, data, out)


def evaluate_one(
    training: Training, preset: Preset, checkpoint: Path, out: Path, timer: Timer, threads: int
) -> dict[str, Any]:
    from training.evaluate import EvaluateConfig, evaluate

    metrics_file = out / "metrics.json"
    if metrics_file.exists():
        return json.loads(metrics_file.read_text())
    config = EvaluateConfig(runs=preset.eval_runs, demos=preset.demos, rerun=True)
    return timer.run(
        f"evaluate {training.name}", evaluate, checkpoint, out, config, threads=threads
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
    from training.report import write_report

    out.mkdir(parents=True, exist_ok=True)
    timer = Timer(out / "timings.json")
    results = []
    for training in preset.trainings:
        print(f"== {preset.name}: {training.name} ==")
        data_config = GenerateConfig(
            task=training.task, station=training.station, runs=preset.data_runs
        )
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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run a preset end to end and write its report")
    p.add_argument("name", nargs="?", help="a preset (see --list)")
    p.add_argument("--list", action="store_true", help="show the presets")
    p.add_argument("--out", default=None, help=f"default {DEFAULT_OUT}/NAME")
    p.add_argument("--data", default=str(DEFAULT_DATA), help="dataset cache folder")
    p.add_argument("--threads", type=non_negative_int, default=0)
    p.add_argument("--data-runs", type=positive_int, default=None, help="override the dataset size")
    p.add_argument("--eval-runs", type=positive_int, default=None, help="override closed-loop runs")
    p.add_argument("--max-epochs", type=positive_int, default=None, help="override the epoch cap")
    p.add_argument(
        "--publish",
        default=None,
        metavar="DIR",
        help="also copy report.md and its figures to DIR (e.g. docs/results)",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    if args.list or not args.name:
        for preset in PRESETS.values():
            print(f"{preset.name:12s} {preset.description}")
            for t in preset.trainings:
                what = f"{t.arch}, dropout {t.dropout}, {t.loss}, {t.station}, {t.task}"
                print(f"{'':14s}- {t.name}: {what}")
        return 0
    preset = get_preset(args.name)
    overrides = {
        k: v
        for k, v in (
            ("data_runs", args.data_runs),
            ("eval_runs", args.eval_runs),
            ("max_epochs", args.max_epochs),
        )
        if v is not None
    }
    notes = tuple(
        f"--{key.replace('_', '-')} {value} instead of the preset's {getattr(preset, key)}"
        for key, value in overrides.items()
        if value != getattr(preset, key)
    )
    preset = replace(preset, **overrides, notes=preset.notes + notes)
    out = Path(args.out) if args.out else DEFAULT_OUT / preset.name
    command = " ".join(["marxbot-mj", *sys.argv[1:]])
    report = run_experiment(
        preset, out, data_root=Path(args.data), threads=args.threads, command=command
    )
    print(f"report: {report}")
    if args.publish:
        from training.report import publish

        copied = publish(out, Path(args.publish))
        print(f"published {len(copied)} files to {args.publish}/")
    print(f"recordings: {out}/*/eval/recordings/ (open one with `marxbot-mj view FILE`)")
    return 0
