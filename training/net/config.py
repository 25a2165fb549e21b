"""The networks' configurations: which of the paper's networks (or ours), and the rule that a
network must see what its task varies. Frozen, validated dataclasses that import no torch, so
the command line builds its options from them and answers `--help` at once. Defaults are the
paper's (docs/PAPER.md, "Networks") unless marked ours.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, ClassVar

from marxbot_mj.episode import tasks
from marxbot_mj.fields import validate
from marxbot_mj.registry import Registry
from marxbot_mj.world import constants as C

GOAL_JOINS = ("fc1", "pose")  # where the goal joins: ScanNet's fc1, or PoseNet's pose estimate
SCAN_INPUTS = (
    "distance",
    "inverse",
)  # training.net.scan_net.ScanNet: the range channel's transform


# The layout of stored configs (a checkpoint's, a run folder's config.json, dagger.json):
# 1 left out fields at their defaults and fields newer than the file; 2 writes every field.
SCHEMA = 2


def read_schema(data: dict[str, Any], what: str) -> int:
    """Pop and check the schema of a stored config dict, in place (none written: 1)."""
    schema = data.pop("schema", 1)
    if schema not in (1, SCHEMA):
        raise ValueError(
            f"this {what} config was written in schema {schema!r}, by another version of "
            f"marxbot-mj (this one reads 1 and {SCHEMA}): use that version, or retrain"
        )
    return schema


def differing_keys(stored: dict, asked: dict, prefix: str = "") -> list[str]:
    """The keys (dotted, into nested configs) whose values differ between two config dicts; a
    key absent from one side (an option left out of to_dict at its default) counts."""
    found = []
    for key in sorted({*stored, *asked}):
        a, b = stored.get(key), asked.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found += differing_keys(a, b, f"{prefix}{key}.")
        elif a != b:
            found.append(prefix + key)
    return found


ARCHS = ("baseline", "maxpool")  # the built-in architectures, registered below


@dataclass(frozen=True)
class Architecture:
    """A policy family: its config class and its model class, registered by name (as LeRobot's
    policy configs are). The model class is named by its import path ("module:Class") and
    imported only when a model is built, so that configs import no torch."""

    name: str
    help: str
    model: str  # "package.module:Class"; its __init__ takes the config
    config: type = field(default=None)  # type: ignore[assignment]  # ModelConfig or a subclass

    def model_class(self) -> type:
        module, _, name = self.model.partition(":")
        return getattr(importlib.import_module(module), name)


def _check(entry: Architecture) -> None:
    if not (isinstance(entry.config, type) and issubclass(entry.config, ModelConfig)):
        raise ValueError(f"{entry.name}: its config must be ModelConfig or a subclass")


ARCHITECTURES: Registry[Architecture] = Registry("arch", _check)
architecture, architectures = ARCHITECTURES.get, ARCHITECTURES.names
unregister_architecture = ARCHITECTURES.unregister


def register_architecture(entry: Architecture) -> Architecture:
    if entry.config is None:
        entry = replace(entry, config=ModelConfig)
    return ARCHITECTURES.register(entry)


_TURNS = "a whole divisor of the 180 rays (1, 2, 3, 4, 5, 6, 9, 10, 12, ...), so the turns are even"


@dataclass(frozen=True)
class ModelConfig:
    """Which of the paper's networks (by name: `NETWORKS`)."""

    arch: str = field(
        default="baseline",
        metadata={"help": "the paper's networks: three convolutions, or max pooling after the "
                  "second", "choices": architectures},
    )  # fmt: skip
    dropout: float = field(
        default=0.0,
        metadata={"help": "dropout after fc1 and fc2; the paper's '+ dropout': 0.5",
                  "low": 0, "below": 1, "what": "a probability"},
    )  # fmt: skip
    goal_conditioned: bool = field(
        default=False,
        metadata={"help": "the goal pose joins fc1's input (Task 2's network)"},
    )
    goal_join: str = field(
        default="fc1",
        metadata={"help": "where the goal joins a goal-conditioned network: fc1 (the paper), or "
                  "pose (ours): the network estimates the station's pose in the robot frame "
                  "from the scan (trained against the true one), turns the goal into the robot "
                  "frame with it, and an MLP maps both to the wheel speeds",
                  "choices": GOAL_JOINS,
                  "retired": {"every": "it was measured worse than fc1 (docs/results/README.md) "
                              "and no preset used it; use --goal-join fc1 (the paper's) or "
                              "pose"}},
    )  # fmt: skip
    scan_input: str = field(
        default="distance",
        metadata={"help": "the range channel the network sees: the distance (m, the paper), or "
                  "its inverse (1/m, ours), which resolves near surfaces more finely",
                  "choices": SCAN_INPUTS},
    )  # fmt: skip
    colour_from: float = field(
        default=0.0,
        metadata={"help": "the colour channels count only for hits at least this far (m), "
                  "fading in over the next half of it (ours: 0.5, full from 0.75 m); nearer, "
                  "the network sees the range alone, whose fine changes place it at the goal, "
                  "where colour edges move a whole ray at a time; 0: colour everywhere (the "
                  "paper)", "low": 0, "below": C.SCAN_RANGE,
                  "what": "a distance (m; the scanner's range; 0: colour everywhere)"},
    )  # fmt: skip

    repair_gaps: int = field(
        default=0,
        metadata={"help": "fill runs of up to this many rays that return nothing between two "
                  "hits on one surface (within 10 cm) by interpolation, before the network "
                  "sees the scan: lost returns (ours, training.net.scan_repair; 0: off)",
                  "low": 0, "high": 10, "what": "a number of rays"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        validate(self)
        # Each arch's config is the class registered for it: a family's own options (and so
        # its behaviour) cannot be dropped by building a plain ModelConfig of its name.
        kind = architecture(self.arch).config
        if not isinstance(self, kind) or (type(self) is not kind and type(self) in _families()):
            raise ValueError(
                f"the {self.arch} network's config is a {kind.__name__} (training.net.config), "
                f"not a {type(self).__name__}"
            )
        pose = self.goal_conditioned and self.goal_join == "pose"
        if pose != isinstance(self, PoseNetConfig):
            raise ValueError(
                "a network whose goal joins through the station's pose estimate is a "
                "PoseNetConfig (training.net.config), and a PoseNetConfig's goal joins so: "
                "--goal-conditioned --goal-join pose"
            )

    @property
    def name(self) -> str:
        return (
            self.arch
            + ("+dropout" if self.dropout else "")
            + ("+goal" if self.goal_conditioned else "")
            + (f"@{self.goal_join}" if self.goal_conditioned and self.goal_join != "fc1" else "")
            + ("+inverse" if self.scan_input == "inverse" else "")
            + (f"+colour{self.colour_from:g}" if self.colour_from else "")
            + (f"+repair{self.repair_gaps}" if self.repair_gaps else "")
        )

    @property
    def colour_fade(self) -> float:
        """Metres over which the colour fades in beyond `colour_from` (half of it)."""
        return self.colour_from / 2

    @property
    def estimates_pose(self) -> bool:
        """Whether the network estimates the station's pose (and is trained against it)."""
        return False

    def to_dict(self) -> dict[str, Any]:
        """Every field, and the schema they are written in (`from_dict` reads older ones);
        `repair_gaps` only where it is on, so every record made before it reads as it did."""
        fields = asdict(self)
        if not fields.get("repair_gaps"):
            fields.pop("repair_gaps", None)
        return {**fields, "schema": SCHEMA}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """The config `data` describes, of its architecture's config class. A field absent from
        a config of schema 1 (no 'schema' key: it left out the fields at their defaults) takes
        its default."""
        data = dict(data)
        read_schema(data, "model")
        if data.get("goal_join") == "pose" and not issubclass(cls, PoseNetConfig):
            return PoseNetConfig.from_dict(data)
        kind = architecture(data.get("arch", "baseline")).config
        if kind is not cls and issubclass(kind, cls):
            return kind.from_dict(data)
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        return cls(**data)

    @classmethod
    def option_variants(cls) -> tuple[type, ...]:
        """The config classes whose fields the command line offers as one set of options."""
        return (ModelConfig, PoseNetConfig, *_families())

    @classmethod
    def family_fields(cls) -> tuple[str, ...]:
        """The fields only this family's config has (refused with another --arch)."""
        return tuple(name for name in cls.__dataclass_fields__ if name not in _BASE_FIELDS)

    @classmethod
    def from_options(cls, values: dict[str, Any]) -> ModelConfig:
        """The config the command line's options describe: the class registered for --arch (a
        PoseNetConfig where a plain network's goal joins through the pose estimate), refusing
        the options of the other families and of the pose network."""
        pose = values.get("goal_conditioned") and values.get("goal_join") == "pose"
        if not pose and values.get("estimate_turns", 1) != 1:
            raise ValueError(
                "estimate_turns averages the station's estimate, so it needs a network that "
                "estimates it: add --goal-conditioned --goal-join pose, or drop --estimate-turns"
            )
        kind = architecture(values.get("arch", "baseline")).config
        for entry in ARCHITECTURES:
            other = entry.config
            for name in other.family_fields() if other is not kind else ():
                default = other.__dataclass_fields__[name].default
                if name not in kind.__dataclass_fields__ and values.get(name, default) != default:
                    raise ValueError(
                        f"{name} is an option of the {getattr(other, 'FAMILY', entry.name)} "
                        f"network: add --arch {entry.name}, or drop --{name.replace('_', '-')}"
                    )
        kind = PoseNetConfig if kind is ModelConfig and pose else kind
        return kind(**{k: v for k, v in values.items() if k in kind.__dataclass_fields__})


def _families() -> tuple[type, ...]:
    """The config classes of the registered families other than the paper's ModelConfig."""
    return tuple(dict.fromkeys(e.config for e in ARCHITECTURES if e.config is not ModelConfig))


@dataclass(frozen=True)
class PoseNetConfig(ModelConfig):
    """Ours for Task 2 (`training.net.pose_net.PoseNet`): the paper's trunk estimates the
    station's pose; the goal, turned into the robot frame with it, drives a control MLP."""

    goal_conditioned: bool = field(
        default=True, metadata={"help": "the goal pose joins fc1's input (Task 2's network)"}
    )
    goal_join: str = field(
        default="pose", metadata=dict(ModelConfig.__dataclass_fields__["goal_join"].metadata)
    )
    estimate_turns: int = field(
        default=1,
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "when driving, average its estimate over this many copies of the scan turned "
                  "evenly round, each turned back (ours: 4, quarter turns; 1: the scan as it "
                  "is); their errors differ, so the mean is finer", "low": 1, "group": "pose",
                  "what": _TURNS},
    )  # fmt: skip

    def __post_init__(self) -> None:
        super().__post_init__()
        if C.SCAN_RAYS % self.estimate_turns:
            raise ValueError(f"estimate_turns must be {_TURNS}, got {self.estimate_turns!r}")

    @property
    def name(self) -> str:
        turns = f"+turns{self.estimate_turns}" if self.estimate_turns > 1 else ""
        return super().name + turns

    @property
    def estimates_pose(self) -> bool:
        return True


_BASE_FIELDS = frozenset(ModelConfig.__dataclass_fields__)
HISTORY = "history"  # ours: the scan-history network (training.net.history_net)
CHUNK = "chunk"  # ours, after ACT: the action-chunking network (training.net.chunk_net)
TRUNKS = ARCHS  # the conv stacks the history and chunking networks run on a scan


@dataclass(frozen=True)
class HistoryNetConfig(ModelConfig):
    """Ours (`training.net.history_net.HistoryNet`): a policy with memory. One of the paper's
    conv stacks (`trunk`) runs on each of the last `history` scans with shared weights; fc1
    sees all their features (and the goal, goal-conditioned), then fc2, fc3 as the paper's."""

    FAMILY: ClassVar[str] = "scan-history"
    arch: str = field(
        default=HISTORY, metadata=dict(ModelConfig.__dataclass_fields__["arch"].metadata)
    )
    history: int = field(
        default=4,
        metadata={"help": f"for --arch {HISTORY}: the scans the network sees, the current one "
                  "first, then the run's earlier ones (a run's first steps repeat its first "
                  "scan)", "low": 1, "high": 64, "what": "a number of scans"},
    )  # fmt: skip
    trunk: str = field(
        default="baseline",
        metadata={"help": f"for --arch {HISTORY} or {CHUNK}: the paper's conv stack the network "
                  "runs on a scan (on each scan of the history, shared weights)",
                  "choices": TRUNKS},
    )  # fmt: skip

    def __post_init__(self) -> None:
        if self.goal_conditioned and self.goal_join != "fc1":
            raise ValueError(f"the {self.arch} network's goal joins at fc1: --goal-join fc1")
        super().__post_init__()

    @property
    def name(self) -> str:
        return f"{self.trunk}+history{self.history}" + super().name[len(self.arch) :]


@dataclass(frozen=True)
class ChunkNetConfig(ModelConfig):
    """Ours, after ACT (Zhao et al. 2023, "action chunking with temporal ensembling";
    `training.net.chunk_net.ChunkNet`): the paper's network (`trunk`) with fc3 predicting the
    next `chunk` wheel commands from the current scan (and goal). Driving, each step's command
    is the weighted mean of the overlapping chunks' predictions for it, weights exp(-m i), i = 0
    the oldest (`ensemble_decay` m; training.stages.ensemble)."""

    FAMILY: ClassVar[str] = "action-chunking"
    arch: str = field(
        default=CHUNK, metadata=dict(ModelConfig.__dataclass_fields__["arch"].metadata)
    )
    chunk: int = field(
        default=8,
        metadata={"help": f"for --arch {CHUNK}: the wheel commands the network predicts, this "
                  "step's and the next ones' (0.1 s each); trained on the expert's next "
                  "commands in the same run, its last one repeated past the run's end",
                  "low": 2, "high": 64, "what": "a number of control steps"},
    )  # fmt: skip
    trunk: str = field(
        default="baseline", metadata=dict(HistoryNetConfig.__dataclass_fields__["trunk"].metadata)
    )
    ensemble_decay: float = field(
        default=0.01,  # ACT's m (their code's k = 0.01)
        metadata={"help": f"for --arch {CHUNK}: ACT's temporal ensembling, weights exp(-m i) "
                  "over the predictions of this step's command, i = 0 the oldest (ACT: 0.01; "
                  "0: their plain mean; negative: the newer count more)"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        if self.goal_conditioned and self.goal_join != "fc1":
            raise ValueError(f"the {self.arch} network's goal joins at fc1: --goal-join fc1")
        if not math.isfinite(self.ensemble_decay) or abs(self.ensemble_decay) > 10:
            raise ValueError(f"ensemble_decay must be in [-10, 10], got {self.ensemble_decay!r}")
        super().__post_init__()

    @property
    def name(self) -> str:
        decay = f"+m{self.ensemble_decay:g}" if self.ensemble_decay != 0.01 else ""
        return f"{self.trunk}+chunk{self.chunk}{decay}" + super().name[len(self.arch) :]


for _name, _help in zip(
    ARCHS,
    (
        "the paper's baseline: three circular convolutions, fc 128, fc 128",
        "the paper's network with max pooling after the second convolution",
    ),
    strict=True,
):
    register_architecture(Architecture(_name, _help, "training.net.pose_net:network"))
register_architecture(
    Architecture(
        HISTORY,
        "ours: a policy with memory, the paper's conv stack (--trunk) on each of the last "
        "--history scans, fc1 on all their features",
        "training.net.history_net:HistoryNet",
        HistoryNetConfig,
    )
)
register_architecture(
    Architecture(
        CHUNK,
        "ours, after ACT: the paper's network (--trunk) predicting the next --chunk wheel "
        "commands, driven by temporal ensembling of the overlapping chunks",
        "training.net.chunk_net:ChunkNet",
        ChunkNetConfig,
    )
)


def check_network_fits_task(goal_conditioned: bool, task: str | None, where: str) -> None:
    """Refuse a network that cannot see what the task varies: a goal-blind one on a task whose
    goal changes from run to run (the same rule for training and for evaluation)."""
    if task is not None and tasks.get(task).goal_conditioned and not goal_conditioned:
        raise ValueError(
            f"{where} is {task}: its goal differs from run to run, so the network must see it; "
            "use a goal-conditioned network (--goal-conditioned)"
        )


# The networks by name: the paper's table and Task 2's.
NETWORKS = {
    "baseline": ModelConfig("baseline"),
    "baseline+dropout": ModelConfig("baseline", dropout=0.5),
    "maxpool": ModelConfig("maxpool"),
    "maxpool+dropout": ModelConfig("maxpool", dropout=0.5),
    "task2": ModelConfig("maxpool", dropout=0.5, goal_conditioned=True),
    "task2@pose": PoseNetConfig("maxpool"),
}
