"""`marxbot-mj bench physics | generate | vector | train`: speed benchmarks that print figures.

`physics`, `generate` and `vector` need no torch (`vector` needs the gym extra); `train`
imports torch when it runs.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import HelpFormatter, add_options, build_or_exit
from marxbot_mj.expert import registry as experts
from marxbot_mj.runner.backend import Simulator
from training.fit.config import TARGETS
from training.stages.presets import PAPER_LABELS


@dataclass(frozen=True)
class Output:
    json: Path | None = field(default=None, metadata={"help": "also write the figures here"})


@dataclass(frozen=True)
class GenerateBench:
    runs: int = field(default=2000, metadata={"help": "Task 1 runs per round (the paper's 2000)"})
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})
    repeat: int = field(default=3, metadata={"help": "rounds; the median round is reported"})
    expert: str | None = field(
        default=None,
        metadata={"help": "the expert to generate with; default: the episode's default",
                  "choices": experts.names},
    )  # fmt: skip
    simulator: Simulator = field(
        default_factory=Simulator, metadata={"help": "the backend generating (and stepping)"}
    )

    def __post_init__(self) -> None:
        for name in ("runs", "repeat"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0: all cores), got {self.threads}")


@dataclass(frozen=True)
class PhysicsBench:
    seconds: float = field(default=2.0, metadata={"help": "time spent on each rate measured"})

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"seconds must be > 0, got {self.seconds}")


@dataclass(frozen=True)
class QualityBench:
    networks: str | None = field(
        default=None,
        metadata={"help": "comma-separated rows (baseline, maxpool+dropout, "
                  "maxpool+dropout-smoothl1, maxpool+dropout-poly); default: all four"},
    )  # fmt: skip
    recipe: str = field(
        default="ours", metadata={"help": "training recipe", "choices": ("ours", "paper")}
    )
    max_minutes: float = field(
        default=15.0, metadata={"help": "give a network up after this many minutes"}
    )
    data_runs: int = field(default=2000, metadata={"help": "expert runs in each dataset"})
    expert: str = field(
        default=PAPER_LABELS["expert"],
        metadata={"help": "who demonstrates: the paper's law, whose labels the paper's R² was "
                  "measured on, or one of ours (smooth: our demonstrations)",
                  "choices": experts.names},
    )  # fmt: skip
    target: str = field(
        default=PAPER_LABELS["target"],
        metadata={"help": "the label learned: the law's wheel speeds before the clamp (as the "
                  "paper's R² values were, docs/BENCHMARKS.md), or the clamped label our recipe "
                  "learns (expert_command_clamped)", "choices": TARGETS},
    )  # fmt: skip


@dataclass(frozen=True)
class VectorBench:
    envs: int = field(default=64, metadata={"help": "robots in the vector env (and runner slots)"})
    episodes: int = field(
        default=3, metadata={"help": "runner runs per slot per round; the vector env matches them"}
    )
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})
    repeat: int = field(default=3, metadata={"help": "rounds; the median round is reported"})

    def __post_init__(self) -> None:
        for name in ("envs", "episodes", "repeat"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0: all cores), got {self.threads}")


@dataclass(frozen=True)
class TrainBench:
    batch_size: int = field(
        default=256, metadata={"help": "samples per step (our recipe's; the paper's: 16384)"}
    )
    networks: str = field(
        default="baseline,maxpool+dropout",
        metadata={"help": "comma-separated networks (training.net.config.NETWORKS)"},
    )

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {self.batch_size}")


BENCHES = {
    "physics": (
        PhysicsBench,
        "bare mj_step, scans and dm_env control steps per second (one thread)",
    ),
    "generate": (GenerateBench, "dataset generation against bare batched physics, in one run"),
    "vector": (
        VectorBench,
        "the Gymnasium vector env against the batch runner's run(), in one run",
    ),
    "train": (TrainBench, "training samples/s and FLOP/s against the matmul rate"),
    "train-to-quality": (
        QualityBench,
        "wall time for each of the paper's networks to reach its row's offline R²",
    ),
}


def add(name: str, parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for bench, (config, text) in BENCHES.items():
        p = sub.add_parser(bench, help=text, description=text, formatter_class=HelpFormatter)
        if config is not None:
            add_options(p, config)
        add_options(p, Output)
        p.set_defaults(run=lambda args, p=p: _run(p, args))


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    output = build_or_exit(parser, Output, args)
    if args.bench == "physics":
        from marxbot_mj.bench import bench_physics

        result = bench_physics(build_or_exit(parser, PhysicsBench, args).seconds)
    elif args.bench == "generate":
        from marxbot_mj.bench import bench_generate

        config = build_or_exit(parser, GenerateBench, args)
        result = bench_generate(
            runs=config.runs, threads=config.threads, repeat=config.repeat, expert=config.expert,
            simulator=config.simulator,
        )  # fmt: skip
    elif args.bench == "vector":
        from marxbot_mj.bench import bench_vector

        config = build_or_exit(parser, VectorBench, args)
        result = bench_vector(
            envs=config.envs, episodes=config.episodes, threads=config.threads, repeat=config.repeat
        )
    elif args.bench == "train":
        from training.studies.bench import bench_train

        config = build_or_exit(parser, TrainBench, args)
        result = bench_train(networks=config.networks.split(","), batch_size=config.batch_size)
    else:
        from training.studies.quality_bench import bench_train_to_quality

        config = build_or_exit(parser, QualityBench, args)
        rows = None if config.networks is None else config.networks.split(",")
        result = bench_train_to_quality(
            rows=rows,
            recipe=config.recipe,
            max_minutes=config.max_minutes,
            data_runs=config.data_runs,
            expert=config.expert,
            target=config.target,
        )
    if output.json:
        from marxbot_mj.data.provenance import provenance

        output.json.parent.mkdir(parents=True, exist_ok=True)
        result = {**result, "provenance": provenance()}  # command, commit, CPU, date
        output.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {output.json}")
    return 0
