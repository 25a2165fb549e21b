"""What an export writes: its format and the choices every format shares (CLI options too)."""

from __future__ import annotations

from dataclasses import dataclass, field

from marxbot_mj.fields import validate

FORMATS = ("lerobot", "robomimic")
# The action column: what a policy should learn (the expert's label), or what the motors got.
ACTIONS = {"expert": "expert_command_clamped", "applied": "applied_command"}
SPLIT_CHOICES = ("all", "train", "validation", "test")
COMPRESSIONS = ("none", "gzip", "lzf")


class ExportError(ValueError):
    """An export that cannot be made as asked; the message says what to change."""


@dataclass(frozen=True)
class ExportConfig:
    format: str = field(
        metadata={"help": "lerobot: LeRobot dataset v3.0 folder (--out DIR); robomimic: "
                  "robomimic HDF5 file (--out FILE.hdf5)", "choices": FORMATS},
    )  # fmt: skip
    action: str = field(
        default="expert",
        metadata={"help": "the action column: the expert's clamped command (the label a "
                  "policy learns), or the command applied to the motors",
                  "choices": tuple(ACTIONS)},
    )  # fmt: skip
    split: str = field(
        default="all",
        metadata={"help": "export every run, or the runs of one split only",
                  "choices": SPLIT_CHOICES},
    )  # fmt: skip
    data_file_size_mb: float = field(
        default=100.0,
        metadata={"help": "lerobot: start the next data (and episodes) parquet file once one "
                  "reaches this size (LeRobot's data_files_size_in_mb)", "above": 0,
                  "what": "a number"},
    )  # fmt: skip
    compression: str = field(
        default="none",
        metadata={"help": "robomimic: HDF5 compression of every array (gzip: smaller, several "
                  "times slower to write; lzf: h5py's own filter)", "choices": COMPRESSIONS},
    )  # fmt: skip
    next_obs: bool = field(
        default=True,
        metadata={"help": "robomimic: also write next_obs (offline-RL algorithms and robomimic's "
                  "default config read it; with --no-next-obs set hdf5_load_next_obs false)"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        validate(self)
