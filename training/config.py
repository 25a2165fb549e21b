"""Configurations of the learning side: which network, how to train it, how to evaluate it.

Frozen, validated dataclasses that import no torch, so the command line builds its options from
them (`marxbot_cli.options`) and answers `--help` at once. Defaults are the paper's (docs/PAPER.md,
"Networks") unless marked ours.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from marxbot_mj.constants import STATIONS
from marxbot_mj.episode import EXPERTS, EpisodeConfig
from marxbot_mj.runs import INITIAL_POSES

ARCHS = ("baseline", "maxpool")
GOAL_JOINS = ("fc1", "every", "pose")  # training.models.ScanNet: where the goal joins
SCAN_INPUTS = ("distance", "inverse")  # training.models.ScanNet: the range channel's transform
LOSSES = ("mse", "smooth_l1", "asinh")  # asinh: training.targets.asinh_loss
NEAR_GOAL_RADIUS = 0.10  # m: TrainConfig.near_goal_weight's states, where the approach is set
DEVICES = ("auto", "cpu", "cuda")
# The expert's clamped label (what DAgger relabels), the command sent to the motors (the same for
# the expert's own clean runs), or the law's raw output before the clamp.
TARGETS = ("expert_command_clamped", "applied_command", "expert_command")
GOAL_TASKS = ("ring_goal",)  # tasks whose goal varies between runs: the network must see it
# Fields of a run that may differ when it is resumed (a longer run, another machine).
# control_epochs, control_expert: only the refit of a pose network's control head after training
# depends on them.
RESUMABLE_CHANGES = ("max_epochs", "device", "control_epochs", "control_expert")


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


def _positive_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


@dataclass(frozen=True)
class ModelConfig:
    """Which of the paper's networks (by name: `NETWORKS`)."""

    arch: str = field(
        default="baseline",
        metadata={"help": "the paper's networks: three convolutions, or max pooling after the "
                  "second", "choices": ARCHS},
    )  # fmt: skip
    dropout: float = field(
        default=0.0, metadata={"help": "dropout after fc1 and fc2; the paper's '+ dropout': 0.5"}
    )
    goal_conditioned: bool = field(
        default=False,
        metadata={"help": "the goal pose joins fc1's input (Task 2's network)"},
    )
    goal_join: str = field(
        default="fc1",
        metadata={"help": "where the goal joins a goal-conditioned network: fc1 (the paper), "
                  "every fully connected layer, or pose (ours): the network estimates the "
                  "station's pose in the robot frame from the scan (trained against the true "
                  "one), turns the goal into the robot frame with it, and an MLP maps both to "
                  "the wheel speeds", "choices": GOAL_JOINS},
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
                  "paper)"},
    )  # fmt: skip
    estimate_turns: int = field(
        default=1,
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "when driving, average its estimate over this many copies of the scan turned "
                  "evenly round, each turned back (ours: 4, quarter turns; 1: the scan as it "
                  "is); their errors differ, so the mean is finer"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"unknown arch {self.arch!r}; choose one of {ARCHS}")
        if (
            isinstance(self.dropout, bool)
            or not isinstance(self.dropout, int | float)
            or not 0.0 <= self.dropout < 1.0
        ):
            raise ValueError(f"dropout must be a probability in [0, 1), got {self.dropout!r}")
        if not isinstance(self.goal_conditioned, bool):
            raise ValueError(f"goal_conditioned must be a bool, got {self.goal_conditioned!r}")
        if self.goal_join not in GOAL_JOINS:
            raise ValueError(
                f"unknown goal_join {self.goal_join!r}; choose one of {', '.join(GOAL_JOINS)}"
            )
        if self.scan_input not in SCAN_INPUTS:
            raise ValueError(
                f"unknown scan_input {self.scan_input!r}; choose one of {', '.join(SCAN_INPUTS)}"
            )
        start = self.colour_from
        if isinstance(start, bool) or not isinstance(start, int | float) or not 0 <= start < 1.5:
            raise ValueError(
                f"colour_from must be a distance in [0, 1.5) m (the scanner's range; 0: colour "
                f"everywhere), got {start!r}"
            )
        turns = self.estimate_turns
        if isinstance(turns, bool) or not isinstance(turns, int) or turns < 1 or 180 % turns:
            raise ValueError(
                f"estimate_turns must be a whole divisor of the 180 rays (1, 2, 3, 4, 5, 6, 9, "
                f"10, 12, ...), so the turns are even, got {turns!r}"
            )
        if turns > 1 and not self.estimates_pose:
            raise ValueError(
                "estimate_turns averages the station's estimate, so it needs a network that "
                "estimates it: add --goal-conditioned --goal-join pose, or drop --estimate-turns"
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
            + (f"+turns{self.estimate_turns}" if self.estimate_turns > 1 else "")
        )

    @property
    def colour_fade(self) -> float:
        """Metres over which the colour fades in beyond `colour_from` (half of it)."""
        return self.colour_from / 2

    @property
    def estimates_pose(self) -> bool:
        """Whether the network estimates the station's pose (and is trained against it)."""
        return self.goal_conditioned and self.goal_join == "pose"

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        if self.scan_input == "distance":  # the paper's input: as written before the option
            del data["scan_input"]
        if self.estimate_turns == 1:  # as written before the option
            del data["estimate_turns"]
        if not self.colour_from:  # as written before the option
            del data["colour_from"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        return cls(**data)


def check_network_fits_task(goal_conditioned: bool, task: str | None, where: str) -> None:
    """Refuse a network that cannot see what the task varies: a goal-blind one on a task whose
    goal changes from run to run (the same rule for training and for evaluation)."""
    if task in GOAL_TASKS and not goal_conditioned:
        raise ValueError(
            f"{where} is {task}: its goal differs from run to run, so the network must see it; "
            "use a goal-conditioned network (--goal-conditioned)"
        )


SCHEDULES = ("constant", "cosine")
NORMALISATIONS = ("none", "wheels", "velocities")  # training.targets
# Two recipes: the paper's, exact; and ours, the default for new runs, chosen by measuring which
# reaches the paper's offline R² soonest on this project's 2-core machine (docs/TRAINING.md,
# "Recipes"). A field left None takes its recipe's value.
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {
        "lr": 1e-3,
        "batch_size": 16384,
        "max_epochs": 500,
        "patience": 20,
        "schedule": "constant",
        "warmup": 0.0,
        "normalise": "none",
        # its networks output the wheels' "target speeds", which Enki clamped: the law's
        # output before the clamp (the labels of its table: experiments.PAPER_LABELS)
        "target": "expert_command",
    },
    "ours": {
        "lr": 1e-3,  # measured best at batch 128-256; 2e-3 ties, 3e-4 is slower
        "batch_size": 256,  # ~520 steps an epoch on 2000 runs; uses 2 threads well
        "max_epochs": 12,
        "patience": 12,  # the cosine schedule ends the run; no early stop before it
        "schedule": "cosine",
        "warmup": 0.0,  # 1 % bought nothing measurable
        "normalise": "velocities",  # calibrates the angular velocity (R² ours)
        "target": "expert_command_clamped",
    },
}


def _from_recipe(name: str, help_text: str) -> dict[str, Any]:
    values = "; ".join(f"{recipe} {settings[name]}" for recipe, settings in RECIPES.items())
    return {"help": f"{help_text} (default from --recipe: {values})"}


# The networks by name: the paper's table and Task 2's.
NETWORKS = {
    "baseline": ModelConfig("baseline"),
    "baseline+dropout": ModelConfig("baseline", dropout=0.5),
    "maxpool": ModelConfig("maxpool"),
    "maxpool+dropout": ModelConfig("maxpool", dropout=0.5),
    "task2": ModelConfig("maxpool", dropout=0.5, goal_conditioned=True),
    "task2@pose": ModelConfig("maxpool", goal_conditioned=True, goal_join="pose"),
}


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    recipe: str = field(
        default="ours",
        metadata={"help": "the paper's settings exactly, or ours (faster to converge here): "
                  "the defaults of the options marked 'from --recipe'",
                  "choices": tuple(RECIPES)},
    )  # fmt: skip
    loss: str = field(
        default="mse",
        metadata={
            "help": "the paper's MSE, Smooth L1 (its experiment 2), or ours: MSE of "
            "asinh(v / 5 mm/s) and asinh(omega / 0.05 rad/s), which weighs the small "
            "commands near the goal as much as the large ones far from it",
            "choices": LOSSES,
        },
    )
    pose_weight: float = field(
        default=100.0,  # Task 2 docking: 30 -> 23 %, 100 -> 37 % (docs/results/README.md)
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "the weight of that estimate's MSE (x, y in m; cos, sin) beside the command's "
                  "loss"},
    )  # fmt: skip
    near_goal_weight: float = field(
        default=1.0,
        metadata={"help": "weigh the command's MSE this many times at states within "
                  "10 cm of the goal (NEAR_GOAL_RADIUS), where the turns that bring a run onto "
                  "the goal's axis are asked for (1: every state alike, as the paper)"},
    )  # fmt: skip
    control_epochs: int = field(
        default=30,  # the oracle's MLP: 10 epochs dock 63 %, 30 dock 91 % (docs/results/README.md)
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "after training, its control head is re-initialised and fitted this many "
                  "epochs on the true poses (training.control_fit); 0 keeps the jointly "
                  "trained head (in a new run)"},
    )  # fmt: skip
    turn_scans: bool = field(
        default=False,
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "train it on every scan turned by a random whole number of rays, its "
                  "estimate turned back, so it learns that the station's look does not depend "
                  "on the robot's heading"},
    )  # fmt: skip
    control_expert: str = field(
        default="aligning",  # Task 2 docking: recorded 47.8, steady 52.8, aligning 62.0 % (dev)
        metadata={"help": "for that refit: whose commands it fits within 15 cm of the goal, "
                  "where the near-goal law decides; an expert's, computed afresh at each "
                  "state (a memoryless network can fit them), or 'recorded': the dataset's",
                  "choices": ("recorded", *EXPERTS)},
    )  # fmt: skip
    lr: float | None = field(
        default=None, metadata=_from_recipe("lr", "Adam's (peak) learning rate")
    )
    batch_size: int | None = field(
        default=None,
        metadata=_from_recipe("batch_size", "samples per step, reshuffled every epoch"),
    )
    max_epochs: int | None = field(
        default=None, metadata=_from_recipe("max_epochs", "at most this many epochs")
    )
    patience: int | None = field(
        default=None,
        metadata=_from_recipe(
            "patience", "stop after this many epochs without a lower validation loss"
        ),
    )
    schedule: str | None = field(
        default=None,
        metadata={**_from_recipe("schedule", "learning rate over the max_epochs: constant, or "
                                 "a cosine decay to 0 after the warm-up"), "choices": SCHEDULES},
    )  # fmt: skip
    warmup: float | None = field(
        default=None,
        metadata=_from_recipe("warmup", "fraction of the steps over which the rate ramps up"),
    )
    normalise: str | None = field(
        default=None,
        metadata={**_from_recipe("normalise", "standardise the targets as (v, omega) or per "
                                 "wheel, so the loss weighs the angular velocity"),
                  "choices": NORMALISATIONS},
    )  # fmt: skip
    target: str | None = field(
        default=None,
        metadata={**_from_recipe("target", "learn the expert's clamped label, the command sent "
                                 "to the motors, or the law's raw output"), "choices": TARGETS},
    )  # fmt: skip
    seed: int = field(default=0, metadata={"help": "initial weights, dropout and shuffling"})
    device: str = field(
        default="auto", metadata={"help": "auto: CUDA when torch sees one", "choices": DEVICES}
    )

    def __post_init__(self) -> None:
        if not isinstance(self.model, ModelConfig):
            raise ValueError("model must be a ModelConfig")
        if self.recipe not in RECIPES:
            raise ValueError(f"unknown recipe {self.recipe!r}; choose one of {tuple(RECIPES)}")
        for name, value in RECIPES[self.recipe].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}; choose one of {LOSSES}")
        for name, low in (("lr", 0.0), ("warmup", None)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or (low is not None and not value > low):
                raise ValueError(f"{name} must be a finite number > {low}, got {value}")
        weight = self.pose_weight
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not weight >= 0:
            raise ValueError(f"pose_weight must be a number >= 0, got {weight!r}")
        if not math.isfinite(weight):
            raise ValueError(f"pose_weight must be finite, got {weight}")
        near = self.near_goal_weight
        if isinstance(near, bool) or not isinstance(near, int | float) or not near > 0:
            raise ValueError(f"near_goal_weight must be a number > 0, got {near!r}")
        if not math.isfinite(near):
            raise ValueError(f"near_goal_weight must be finite, got {near}")
        if near != 1 and self.loss != "mse":
            raise ValueError(
                f"near_goal_weight weighs the MSE; with --loss {self.loss} use --near-goal-weight 1"
            )
        if not 0 <= self.warmup < 1:
            raise ValueError(f"warmup must be a fraction in [0, 1), got {self.warmup}")
        for name in ("batch_size", "max_epochs", "patience"):
            _positive_int(name, getattr(self, name))
        epochs = self.control_epochs
        if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 0:
            raise ValueError(f"control_epochs must be an integer >= 0, got {epochs!r}")
        if not isinstance(self.turn_scans, bool):
            raise ValueError(f"turn_scans must be a bool, got {self.turn_scans!r}")
        if self.turn_scans and not self.model.estimates_pose:
            raise ValueError(
                "turn_scans turns the station's estimate back, so it needs a network that "
                "estimates it: add --goal-conditioned --goal-join pose, or drop --turn-scans"
            )
        if self.control_expert not in ("recorded", *EXPERTS):
            raise ValueError(
                f"unknown control_expert {self.control_expert!r}; choose 'recorded' or one of "
                f"{', '.join(EXPERTS)}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name, choices in (
            ("schedule", SCHEDULES),
            ("normalise", NORMALISATIONS),
            ("target", TARGETS),
            ("device", DEVICES),
        ):
            if getattr(self, name) not in choices:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; choose one of {choices}")

    def to_dict(self) -> dict[str, Any]:
        data = {**asdict(self), "model": self.model.to_dict()}  # its own rule for old keys
        if self.near_goal_weight == 1:  # configs as written before the option
            del data["near_goal_weight"]
        if not self.model.estimates_pose:  # no pose loss: configs as written before the option
            for name in ("pose_weight", "control_epochs", "control_expert", "turn_scans"):
                del data[name]
        elif not self.turn_scans:  # configs as written before the option
            del data["turn_scans"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown train config keys {sorted(unknown)}")
        model = ModelConfig.from_dict(data.pop("model", {}))
        if model.estimates_pose and "control_expert" not in data:
            data["control_expert"] = "recorded"  # written before the option: what it did then
        return cls(model=model, **data)


@dataclass(frozen=True)
class EvaluateConfig:
    runs: int = field(default=2000, metadata={"help": "closed-loop runs from unseen starts"})
    seed: int = field(
        default=1, metadata={"help": "seed of the starts (not the training data's 0: unseen)"}
    )
    station: str | None = field(
        default=None,
        metadata={"help": "default: the station the network was trained on",
                  "choices": STATIONS},
    )  # fmt: skip
    initial_poses: str = field(
        default="uniform",
        metadata={"help": "where the runs start", "choices": INITIAL_POSES},
    )
    demos: bool = field(
        default=True,
        metadata={"help": "also drive from the paper's demo starts, for the trajectory figures"},
    )
    rerun: bool = field(default=False, metadata={"help": "write rerun recordings of a few runs"})
    figures: bool = field(default=True, metadata={"help": "draw the comparison figures (PNG)"})

    def __post_init__(self) -> None:
        _positive_int("runs", self.runs)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.initial_poses not in INITIAL_POSES:
            raise ValueError(
                f"unknown initial poses {self.initial_poses!r}: "
                f"choose one of {', '.join(INITIAL_POSES)}"
            )


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger (Ross et al. 2011): rounds of rollouts of the current learner mixed with the
    expert (the expert's command with probability beta), every visited state labelled by the
    expert, all rounds' data aggregated, a network trained on them after each round."""

    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data_runs: int = field(default=2000, metadata={"help": "expert runs of round 0 (paper)"})
    data_seed: int = field(default=0, metadata={"help": "seed of round 0's expert runs"})
    rounds: int = field(default=4, metadata={"help": "DAgger rounds after round 0"})
    runs_per_round: int = field(default=1000, metadata={"help": "mixture runs in each round"})
    beta: float = field(
        default=0.5, metadata={"help": "round 1's probability of the expert's command"}
    )
    beta_decay: float = field(
        default=0.5, metadata={"help": "beta of round k = beta * beta_decay^(k - 1)"}
    )
    warm_start: bool = field(
        default=False,
        metadata={"help": "start each round's training from the last round's network (else "
                  "afresh)"},
    )  # fmt: skip
    eval_runs: int = field(
        default=500, metadata={"help": "closed-loop runs measured after each round"}
    )
    eval_seed: int = field(
        default=2, metadata={"help": "seed of those runs (not a training seed: unseen starts)"}
    )

    def __post_init__(self) -> None:
        for name in ("data_runs", "runs_per_round", "eval_runs"):
            _positive_int(name, getattr(self, name))
        if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or self.rounds < 0:
            raise ValueError(f"rounds must be an integer >= 0, got {self.rounds!r}")
        for name in ("beta", "beta_decay"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        for name in ("data_seed", "eval_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        if self.eval_seed == self.data_seed:
            raise ValueError("eval_seed must differ from data_seed: evaluate on unseen starts")
        check_network_fits_task(self.train.model.goal_conditioned, self.episode.task, "the task")

    def beta_of(self, round_: int) -> float:
        """The expert's share of round `round_` (round 0 is the expert's alone)."""
        return 1.0 if round_ == 0 else self.beta * self.beta_decay ** (round_ - 1)

    def round_seed(self, round_: int) -> int:
        """The seed of round k's starts, apart from round 0's and the evaluations'."""
        return self.data_seed if round_ == 0 else 1000 + self.data_seed + round_

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "train": self.train.to_dict()}
