"""`marxbot-mj robustness`: a controller under each perturbation (docs/ROBUSTNESS.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit
from marxbot_cli.simulation import thread_count


@dataclass(frozen=True)
class RobustnessCommand:
    model: Path = field(metadata={"help": "a run folder, a released controller or a checkpoint"})
    out: Path = field(metadata={"help": "folder of the cells' evaluations and the report"})
    runs: int = field(default=100, metadata={"help": "closed-loop runs per cell", "low": 1})
    seed: int = field(
        default=4242,
        metadata={"help": "seed of the starts, the same in every cell (not a training seed)",
                  "low": 0},
    )  # fmt: skip
    only: str = field(
        default="",
        metadata={"help": "comma-separated perturbations to run beside 'clean' (e.g. "
                  "scan_noise,lag_steps,realistic); default: the whole matrix"},
    )  # fmt: skip
    threads: int = field(default=0, metadata={"help": "simulation threads; 0: all cores"})


def add(name: str, parser: argparse.ArgumentParser) -> None:
    add_options(parser, RobustnessCommand)
    parser.set_defaults(run=lambda args: _run(build_or_exit(parser, RobustnessCommand, args)))


def _run(command: RobustnessCommand) -> int:
    from training.stages.robustness import run_robustness

    only = tuple(o.strip() for o in command.only.split(",") if o.strip())
    record = run_robustness(
        command.model, command.out, runs=command.runs, seed=command.seed, only=only,
        threads=thread_count(command.threads),
    )  # fmt: skip
    for name, cell in record["cells"].items():
        learned, expert = cell["learned"], cell["expert"]
        print(
            f"{name:24s} learned docking {learned['success_docking']:6.1%} strict "
            f"{learned['success_strict']:6.1%} contact {learned['station_contact_fraction']:5.1%}"
            f" | expert docking {expert['success_docking']:6.1%}"
        )
    print(f"report: {command.out / 'report.md'}; cells: {command.out / 'robustness.json'}")
    return 0
