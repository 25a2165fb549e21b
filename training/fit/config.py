"""How a network is trained: the recipes (the paper's and ours) and `TrainConfig`. Frozen,
validated, torch-free (the command line reads it). Defaults are the paper's unless marked ours.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from marxbot_mj.episode.perturbations import Perturbations
from marxbot_mj.expert import registry as experts
from marxbot_mj.fields import validate
from training.fit.augment import check_augment
from training.net.config import SCHEMA, ModelConfig, read_schema

LOSSES = ("mse", "smooth_l1")
DEVICES = ("auto", "cpu", "cuda")
# The expert's clamped label (what DAgger relabels), or the law's raw output before the clamp.
TARGETS = ("expert_command_clamped", "expert_command")
# Option values measured worse and used by no preset, removed: what replaced them. Their
# measurements stay in the docs.
RETIRED = {
    "loss": {"asinh": "it docked 90.4 % against 97-99 % with the MSE (docs/TRAINING.md, 'The "
             "asinh loss'); use --loss mse (the default) or smooth_l1"},
    "normalise": {"wheels": "no preset used it and it calibrates the angular velocity less "
                  "than (v, omega) does; use --normalise velocities (ours) or none (the paper's)"},
    "target": {"applied_command": "for the expert's own runs it is the clamped label itself, "
               "and no preset used it; use --target expert_command_clamped (ours) or "
               "expert_command (the paper's)"},
}  # fmt: skip
# Fields of a run that may differ when it is resumed (a longer run, another machine).
# control_epochs, control_expert: only the refit of a pose network's control head after training
# depends on them.
RESUMABLE_CHANGES = ("max_epochs", "device", "control_epochs", "control_expert")


SCHEDULES = ("constant", "cosine")
NORMALISATIONS = ("none", "velocities")  # training.fit.targets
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


def _from_recipe(name: str, help_text: str, **rules: Any) -> dict[str, Any]:
    values = "; ".join(f"{recipe} {settings[name]}" for recipe, settings in RECIPES.items())
    return {"help": f"{help_text} (default from --recipe: {values})", "group": "recipe", **rules}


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
        metadata={"help": "the paper's MSE, or Smooth L1 (its experiment 2)",
                  "choices": LOSSES, "retired": RETIRED["loss"]},
    )  # fmt: skip
    pose_weight: float = field(
        default=100.0,  # Task 2 docking: 30 -> 23 %, 100 -> 37 % (docs/results/README.md)
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "the weight of that estimate's MSE (x, y in m; cos, sin) beside the command's "
                  "loss", "low": 0, "group": "pose"},
    )  # fmt: skip
    near_goal_weight: float = field(
        default=1.0,
        metadata={"help": "weigh the command's MSE this many times at states within "
                  "10 cm of the goal (constants.NEAR_GOAL_WEIGHT_RADIUS), where the turns that "
                  "bring a run onto the goal's axis are asked for (1: every state alike, as the "
                  "paper)", "above": 0},
    )  # fmt: skip
    control_epochs: int = field(
        default=30,  # the oracle's MLP: 10 epochs dock 63 %, 30 dock 91 % (docs/results/README.md)
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "after training, its control head is re-initialised and fitted this many "
                  "epochs on the true poses (training.fit.control_fit); 0 keeps the jointly "
                  "trained head (in a new run)", "low": 0, "group": "pose"},
    )  # fmt: skip
    augment: Perturbations = field(
        default_factory=Perturbations
    )  # scan perturbations drawn afresh on every batch (training.fit.augment); the options
    # are the perturbations' own (--ray-dropout ...): only the scan-side ones apply
    turn_scans: bool = field(
        default=False,
        metadata={"help": "for a network that estimates the station's pose (--goal-join pose): "
                  "train it on every scan turned by a random whole number of rays, its "
                  "estimate turned back, so it learns that the station's look does not depend "
                  "on the robot's heading", "group": "pose"},
    )  # fmt: skip
    control_expert: str = field(
        default="aligning",  # Task 2 docking: recorded 47.8, steady 52.8, aligning 62.0 % (dev)
        metadata={"help": "for that refit: whose commands it fits within 15 cm of the goal, "
                  "where the near-goal law decides; an expert's, computed afresh at each "
                  "state (a memoryless network can fit them), or 'recorded': the dataset's",
                  "choices": lambda: ("recorded", *experts.names()), "group": "pose"},
    )  # fmt: skip
    lr: float | None = field(
        default=None, metadata=_from_recipe("lr", "Adam's (peak) learning rate", above=0)
    )
    batch_size: int | None = field(
        default=None,
        metadata=_from_recipe("batch_size", "samples per step, reshuffled every epoch",
                              low=1, what="a positive integer"),
    )  # fmt: skip
    max_epochs: int | None = field(
        default=None,
        metadata=_from_recipe("max_epochs", "at most this many epochs", low=1,
                              what="a positive integer"),
    )  # fmt: skip
    patience: int | None = field(
        default=None,
        metadata=_from_recipe("patience", "stop after this many epochs without a lower "
                              "validation loss", low=1, what="a positive integer"),
    )  # fmt: skip
    schedule: str | None = field(
        default=None,
        metadata=_from_recipe("schedule", "learning rate over the max_epochs: constant, or a "
                              "cosine decay to 0 after the warm-up", choices=SCHEDULES),
    )  # fmt: skip
    warmup: float | None = field(
        default=None,
        metadata=_from_recipe("warmup", "fraction of the steps over which the rate ramps up",
                              low=0, below=1, what="a fraction"),
    )  # fmt: skip
    normalise: str | None = field(
        default=None,
        metadata=_from_recipe("normalise", "standardise the targets as (v, omega), so the loss "
                              "weighs the angular velocity", choices=NORMALISATIONS,
                              retired=RETIRED["normalise"]),
    )  # fmt: skip
    target: str | None = field(
        default=None,
        metadata=_from_recipe("target", "learn the expert's clamped label, or the law's raw "
                              "output", choices=TARGETS, retired=RETIRED["target"]),
    )  # fmt: skip
    seed: int = field(
        default=0,
        metadata={"help": "initial weights, dropout and shuffling", "low": 0,
                  "what": "a non-negative integer", "group": "common"},
    )  # fmt: skip
    device: str = field(
        default="auto",
        metadata={"help": "auto: CUDA when torch sees one", "choices": DEVICES, "group": "common"},
    )

    def __post_init__(self) -> None:
        if not isinstance(self.model, ModelConfig):
            raise ValueError("model must be a ModelConfig")
        if self.recipe not in RECIPES:  # before the recipe's values are taken
            raise ValueError(f"unknown recipe {self.recipe!r}: choose one of {', '.join(RECIPES)}")
        for name, value in RECIPES[self.recipe].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        validate(self)
        if self.near_goal_weight != 1 and self.loss != "mse":
            raise ValueError(
                f"near_goal_weight weighs the MSE; with --loss {self.loss} use --near-goal-weight 1"
            )
        if not isinstance(self.augment, Perturbations):
            raise ValueError("augment must be a Perturbations")
        check_augment(self.augment.perturbed())
        if self.turn_scans and not self.model.estimates_pose:
            raise ValueError(
                "turn_scans turns the station's estimate back, so it needs a network that "
                "estimates it: add --goal-conditioned --goal-join pose, or drop --turn-scans"
            )

    def to_dict(self) -> dict[str, Any]:
        """Every field, and the schema they are written in (`from_dict` reads older ones)."""
        return {**asdict(self), "model": self.model.to_dict(), "augment": self.augment.perturbed(),
                "schema": SCHEMA}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        schema = read_schema(data, "train")
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown train config keys {sorted(unknown)}")
        model = ModelConfig.from_dict(data.pop("model", {}))
        data["augment"] = Perturbations(**data.get("augment", {}))
        if schema == 1 and model.estimates_pose and "control_expert" not in data:
            data["control_expert"] = "recorded"  # written before the option: what it did then
        return cls(model=model, **data)
