"""How a network is trained: the recipes (the paper's and ours) and `TrainConfig`. Frozen,
validated, torch-free (the command line reads it). Defaults are the paper's unless marked ours.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from marxbot_mj.episode.rules import EXPERTS
from training.net.config import ModelConfig, _positive_int

LOSSES = ("mse", "smooth_l1", "asinh")  # asinh: training.fit.targets.asinh_loss
DEVICES = ("auto", "cpu", "cuda")
# The expert's clamped label (what DAgger relabels), the command sent to the motors (the same for
# the expert's own clean runs), or the law's raw output before the clamp.
TARGETS = ("expert_command_clamped", "applied_command", "expert_command")
# Fields of a run that may differ when it is resumed (a longer run, another machine).
# control_epochs, control_expert: only the refit of a pose network's control head after training
# depends on them.
RESUMABLE_CHANGES = ("max_epochs", "device", "control_epochs", "control_expert")


SCHEDULES = ("constant", "cosine")
NORMALISATIONS = ("none", "wheels", "velocities")  # training.fit.targets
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
                  "10 cm of the goal (constants.NEAR_GOAL_WEIGHT_RADIUS), where the turns that "
                  "bring a run onto the goal's axis are asked for (1: every state alike, as the "
                  "paper)"},
    )  # fmt: skip
    control_epochs: int = field(
        default=30,  # the oracle's MLP: 10 epochs dock 63 %, 30 dock 91 % (docs/results/README.md)
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "after training, its control head is re-initialised and fitted this many "
                  "epochs on the true poses (training.fit.control_fit); 0 keeps the jointly "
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
