"""`marxbot-mj export`: a dataset in the layout LeRobot or robomimic reads (docs/EXPORT.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from marxbot_cli.options import add_options, build_or_exit
from marxbot_mj.data.export.config import ExportConfig


@dataclass(frozen=True)
class ExportCommand:
    dataset: Path = field(
        metadata={"help": "dataset folder (marxbot-mj generate --out)", "positional": True}
    )
    out: Path = field(
        metadata={"help": "lerobot: the dataset folder to write; robomimic: the .hdf5 file"}
    )
    overwrite: bool = field(
        default=False, metadata={"help": "replace an earlier export of the same format at --out"}
    )


def add(name: str, parser: argparse.ArgumentParser) -> None:
    add_options(parser, ExportCommand)
    add_options(parser, ExportConfig)
    parser.set_defaults(run=lambda args: _export(parser, args))


def _export(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from marxbot_mj.data.export import export

    command = build_or_exit(parser, ExportCommand, args)
    config = build_or_exit(parser, ExportConfig, args)
    summary = export(command.dataset, command.out, config, overwrite=command.overwrite)
    print(
        f"{summary['format']}: {summary['episodes']} episodes, {summary['frames']} frames "
        f"-> {summary['out']} ({summary['megabytes']} MB, {summary['seconds']} s)"
    )
    return 0
