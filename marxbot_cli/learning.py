"""The learning commands: `train`, `evaluate`, `experiment` (torch is imported only to run them)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit
from marxbot_cli.simulation import RAY_HELP, thread_count
from marxbot_mj.episode.perturbations import Perturbations
from marxbot_mj.runner.backend import Simulator
from training.fit.config import TrainConfig
from training.stages.config import DaggerConfig, EvaluateConfig
from training.stages.presets import DEFAULT_DATA, DEFAULT_OUT, PRESETS


@dataclass(frozen=True)
class TrainCommand:
    data: Path = field(
        metadata={"help": "dataset folder (marxbot-mj generate --out), or several joined by "
                  "commas: their runs trained on together, each keeping its own split by run "
                  "(e.g. clean and domain-randomised demonstrations)"},
    )  # fmt: skip
    out: Path = field(metadata={"help": "run folder; an unfinished run there is resumed"})
    overwrite: bool = field(
        default=False,
        metadata={"help": "start afresh instead of resuming (only the files the earlier run "
                  "wrote are removed)"},
    )  # fmt: skip
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})

    @property
    def datasets(self) -> Path | list[Path]:
        """The one folder, or the folders `--data` joins by commas."""
        parts = [Path(p) for p in str(self.data).split(",") if p]
        return parts[0] if len(parts) == 1 else parts


@dataclass(frozen=True)
class EvaluateCommand:
    model: Path = field(
        metadata={"help": "a run folder written by `train` (or its checkpoint); several joined "
                  "by commas drive as one, the mean of their commands (an ensemble)"}
    )  # fmt: skip
    out: Path = field(metadata={"help": "folder for the runs, metrics, figures and recordings"})
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})
    overwrite: bool = field(
        default=False,
        metadata={"help": "replace an earlier evaluation in --out (only the files it wrote) "
                  "instead of reusing its finished run sets"},
    )  # fmt: skip


@dataclass(frozen=True)
class ExperimentCommand:
    name: str | None = field(
        default=None,
        metadata={"help": "the preset to run (see --list)", "positional": True,
                  "choices": tuple(PRESETS)},
    )  # fmt: skip
    list: bool = field(default=False, metadata={"help": "show the presets and stop"})
    out: Path | None = field(default=None, metadata={"help": f"default: {DEFAULT_OUT}/NAME"})
    data: Path = field(default=DEFAULT_DATA, metadata={"help": "dataset cache folder"})
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})
    data_runs: int | None = field(default=None, metadata={"help": "override the dataset size"})
    eval_runs: int | None = field(default=None, metadata={"help": "override closed-loop runs"})
    max_epochs: int | None = field(default=None, metadata={"help": "override the epoch cap"})
    recipe: str | None = field(
        default=None,
        metadata={"help": "override the preset's training recipe", "choices": ("ours", "paper")},
    )
    publish: Path | None = field(
        default=None,
        metadata={"help": "also copy report.md and its figures to this folder (docs/results)"},
    )
    ray: str | None = field(
        default=None,
        metadata={"help": RAY_HELP + "; the trainings, then the evaluations, run in parallel, "
                  "each task on --threads CPUs (0: this machine's core count)"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        for name in ("data_runs", "eval_runs", "max_epochs"):  # recipe: checked by choices
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")


@dataclass(frozen=True)
class DaggerCommand:
    out: Path = field(
        metadata={"help": "folder of the rounds (resumed; a larger --rounds adds rounds)"}
    )
    round_zero: Path | None = field(
        default=None,
        metadata={"help": "a dataset of round 0's expert runs made before (else generated)"},
    )
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})


@dataclass(frozen=True)
class ReleaseCommand:
    train: Path = field(metadata={"help": "a training run folder (or a DAgger round's train/)"})
    eval: Path = field(metadata={"help": "its evaluation folder (marxbot-mj evaluate --out)"})
    out: Path = field(metadata={"help": "the released controller's folder, e.g. models/NAME"})
    name: str = field(metadata={"help": "the controller's name, for its model card"})
    overwrite: bool = field(
        default=False,
        metadata={"help": "replace an earlier release in --out (only the files it wrote)"},
    )
    seed_evals: str = field(
        default="",
        metadata={"help": "comma-separated evaluation folders of the same recipe's other "
                  "training seeds, on the same starts: the card adds mean and spread over all"},
    )  # fmt: skip


def add(name: str, parser: argparse.ArgumentParser) -> None:
    if name == "release":
        add_options(parser, ReleaseCommand)
        parser.set_defaults(run=lambda args: _release(build_or_exit(parser, ReleaseCommand, args)))
    elif name == "dagger":
        add_options(parser, DaggerConfig, exclude=("augment",))  # the episode has them
        add_options(parser, DaggerCommand)
        add_options(parser, Simulator)
        parser.set_defaults(run=lambda args: _dagger(parser, args))
    elif name == "train":
        add_options(parser, TrainConfig)
        add_options(parser, TrainCommand)
        parser.set_defaults(run=lambda args: _train(parser, args))
    elif name == "evaluate":
        add_options(parser, EvaluateConfig)
        add_options(parser, EvaluateCommand)
        add_options(parser, Simulator)
        add_options(parser, Perturbations)
        parser.set_defaults(run=lambda args: _evaluate(parser, args))
    else:
        add_options(parser, ExperimentCommand)
        parser.set_defaults(
            run=lambda args: _experiment(build_or_exit(parser, ExperimentCommand, args))
        )


def _train(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from training.fit.train import train

    config = build_or_exit(parser, TrainConfig, args)
    command = build_or_exit(parser, TrainCommand, args)
    path = train(
        config, command.datasets, command.out, progress=command.progress,
        overwrite=command.overwrite,
    )  # fmt: skip
    print(f"checkpoint: {path}")
    return 0


def _dagger(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from training.stages.dagger import run_dagger

    config = build_or_exit(parser, DaggerConfig, args)
    command = build_or_exit(parser, DaggerCommand, args)
    simulator = build_or_exit(parser, Simulator, args)
    state = run_dagger(
        config, command.out, round_zero=command.round_zero,
        threads=thread_count(command.threads), simulator=simulator,
    )  # fmt: skip
    for row in state["rounds"]:
        print(
            f"round {row['round']} (beta {row['beta']:g}): docking {row['success_docking']:.1%}, "
            f"strict {row['success_strict']:.1%}, median final error "
            f"{row['final_position_error_m'] * 100:.2f} cm"
        )
    print(f"rounds: {command.out / 'dagger.json'}; figure: {command.out / 'figures/rounds.png'}")
    return 0


def _dataset_configs(info: dict) -> list[dict]:
    """What made each dataset a run trained on: the one the run records, or, for a run on
    several (`train --data A,B`), each one's own record, read from its folder."""
    paths = info["dataset"].get("paths", [])
    if len(paths) <= 1:
        return [info["dataset"].get("config", {})]
    from marxbot_mj.data.dataset import Dataset

    missing = [p for p in paths if not Path(p).is_dir()]
    if missing:
        raise SystemExit(
            f"marxbot-mj release: the run trained on {len(paths)} datasets and {missing[0]} is "
            "gone: the card's commands are written from each dataset's record, so release it "
            "where its datasets are"
        )
    return [Dataset.open(p, verify=False).config for p in paths]


def _release(command: ReleaseCommand) -> int:
    """Release a run with a model card whose commands rebuild it from scratch."""
    from marxbot_cli.options import flags_of
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import GenerateConfig
    from training.net.checkpoint import load_checkpoint
    from training.stages.release import episode_of, release

    info = load_checkpoint(command.train).info
    metrics = json.loads((command.eval / "metrics.json").read_text())
    train = TrainConfig.from_dict(info["train"])
    dagger_file = command.train.parent.parent / "dagger.json"
    several = None  # the datasets a run trained on together, when it is no DAgger round
    if dagger_file.exists():  # a DAgger round: its own command rebuilds every round
        config = json.loads(dagger_file.read_text())["config"]
        round_ = command.train.parent.name.removeprefix("round_")
        if round_.isdigit():  # rebuild up to this round, not the last one run
            config["rounds"] = int(round_)
        dagger = DaggerConfig(
            episode=EpisodeConfig(**config.pop("episode")),
            train=TrainConfig.from_dict(config.pop("train")),
            **config,
        )
        build = [" ".join(["marxbot-mj dagger", *flags_of(dagger), "--out logs/dagger/run"])]
        trained = f"logs/dagger/run/{command.train.parent.name}/train"
    else:
        datasets = several = _dataset_configs(info)  # each dataset, as it was made
        folders = ["logs/data/run"] if len(datasets) == 1 else [
            f"logs/data/run{i}" for i in range(len(datasets))
        ]  # fmt: skip
        build = []
        for made, folder in zip(datasets, folders, strict=True):
            run_set = {k: made[k] for k in ("runs", "seed", "initial_poses", "goal") if k in made}
            if "goal" in run_set:
                run_set["goal"] = tuple(run_set["goal"])
            data = GenerateConfig(EpisodeConfig(**episode_of(made)), **run_set)
            build.append(" ".join(["marxbot-mj generate", *flags_of(data, keep=("task", "station")),
                                   f"--out {folder}"]))  # fmt: skip
        train_flags = flags_of(train, keep=("arch",))
        build.append(" ".join([f"marxbot-mj train --data {','.join(folders)}", *train_flags,
                               "--out logs/train/run"]))  # fmt: skip
        trained = "logs/train/run"
    evaluate = EvaluateConfig(**metrics["config"])
    build.append(
        " ".join(
            [
                "marxbot-mj evaluate --model",
                trained,
                *flags_of(evaluate, keep=("runs", "seed")),
                "--out logs/eval/run",
            ]
        )
    )
    others = [Path(p) / "metrics.json" for p in command.seed_evals.split(",") if p]
    out = release(command.train, command.eval / "metrics.json", command.out, name=command.name,
                  reproduce=build, seed_metrics=others, overwrite=command.overwrite,
                  datasets=several)  # fmt: skip
    size = (out / "checkpoint.safetensors").stat().st_size / 1e6
    print(f"released {command.name} to {out}/ ({size:.1f} MB)")
    return 0


def _evaluate(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from training.stages.evaluate import evaluate, format_metrics

    config = build_or_exit(parser, EvaluateConfig, args)
    command = build_or_exit(parser, EvaluateCommand, args)
    world = build_or_exit(parser, Perturbations, args)  # the runs' world: perfect unless given
    simulator = build_or_exit(parser, Simulator, args)
    metrics = evaluate(
        command.model, command.out, config, threads=thread_count(command.threads),
        overwrite=command.overwrite, perturbations=world, simulator=simulator,
    )  # fmt: skip
    print(format_metrics(metrics))
    print(f"metrics: {command.out / 'metrics.json'}; figures: {command.out / 'figures'}/")
    if metrics.get("recordings"):
        print(f"recordings: {command.out / 'recordings'}/ (open with `marxbot-mj view FILE`)")
    return 0


def _describe(preset, training) -> str:
    """One line of `experiment --list`: what a preset's training trains, on what."""
    config, episode = preset.train_config(training), training.episode
    model = config.model
    what = f"{model.arch}, dropout {model.dropout}, range as {model.scan_input}, {config.loss}, " \
           f"{episode.station}, {episode.task}, '{episode.expert}' expert"  # fmt: skip
    if model.colour_from:
        what += f", colour from {model.colour_from:g} m"
    if config.near_goal_weight != 1:
        what += f", near-goal weight {config.near_goal_weight:g}"
    if model.goal_conditioned:
        what += f", goal joins at {model.goal_join}"
    if config.turn_scans:
        what += ", trained on turned scans"
    if model.estimates_pose and model.estimate_turns > 1:
        what += f", estimate averaged over {model.estimate_turns} turns"
    rounds = f", {training.dagger_rounds} DAgger rounds" if training.dagger_rounds else ""
    return f"{what}, seed {config.seed}{rounds}"


def _experiment(command: ExperimentCommand) -> int:
    from training.stages.experiment import run_experiment

    if command.list or not command.name:
        for preset in PRESETS.values():
            print(
                f"{preset.name:12s} {preset.description}\n{'':14s}{preset.data_runs} expert runs "
                f"per dataset, the {preset.recipe} recipe, {preset.eval_runs} closed-loop runs; "
                f"about {preset.minutes():.0f} min on a 2-core AMD EPYC (AVX2) VM (an "
                "estimate from its measured rates, training.stages.presets.RATES)"
            )
            for t in preset.trainings:
                print(f"{'':14s}- {t.name}: {_describe(preset, t)}")
        return 0
    preset = PRESETS[command.name]
    overrides = {
        key: value
        for key in ("data_runs", "eval_runs", "max_epochs", "recipe")
        if (value := getattr(command, key)) is not None
    }
    notes = tuple(
        f"--{key.replace('_', '-')} {value} instead of the preset's {getattr(preset, key)}"
        for key, value in overrides.items()
        if value != getattr(preset, key)
    )
    preset = replace(preset, **overrides, notes=preset.notes + notes)
    out = command.out or DEFAULT_OUT / preset.name
    line = " ".join(["marxbot-mj", *sys.argv[1:]])
    if command.ray:
        from training.stages.ray_experiment import run_experiment_on_ray

        report = run_experiment_on_ray(
            preset, out, address=command.ray, data_root=command.data, threads=command.threads,
            command=line,
        )  # fmt: skip
    else:
        report = run_experiment(
            preset, out, data_root=command.data, threads=thread_count(command.threads), command=line
        )
    from training.stages.evaluate import headline

    print("closed loop (the network from the scan alone):")
    for training in preset.trainings:
        metrics_file = out / training.name / "eval" / "metrics.json"
        if metrics_file.exists():
            print("  " + headline(json.loads(metrics_file.read_text()), training.name))
    print(f"report: {report}")
    if command.publish:
        from training.stages.report import publish

        copied = publish(out, command.publish)
        print(f"published {len(copied)} files to {command.publish}/")
    print(f"recordings: {out}/*/eval/recordings/ (open one with `marxbot-mj view FILE`)")
    return 0
