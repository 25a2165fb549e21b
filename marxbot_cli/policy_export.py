"""`marxbot-mj export-policy`: a trained controller as one ONNX file, its input transform and
clamp in the graph, the metadata `evaluate` needs in the file (docs/ONNX.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit


@dataclass(frozen=True)
class ExportPolicyCommand:
    model: Path = field(
        metadata={
            "help": "a run folder written by `train` (or its checkpoint), or models/NAME",
            "positional": True,
        }
    )
    out: Path = field(metadata={"help": "the .onnx file to write (replaced if it exists)"})


def add(name: str, parser: argparse.ArgumentParser) -> None:
    add_options(parser, ExportPolicyCommand)
    parser.set_defaults(run=lambda args: _export_policy(parser, args))


def _export_policy(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from training.stages.onnx_policy import export_policy

    command = build_or_exit(parser, ExportPolicyCommand, args)
    summary = export_policy(command.model, command.out)
    print(
        f"{summary['out']}: {summary['task']} at {summary['station']}, inputs "
        f"{', '.join(summary['inputs'])} -> {summary['output']} (m/s, clamp "
        f"{summary['clamp'].replace('_', ' ')}); evaluate it with `marxbot-mj evaluate --model "
        f"{summary['out']} --out DIR`"
    )
    return 0
