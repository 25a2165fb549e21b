"""What the stages above training take: a closed-loop evaluation and DAgger's rounds."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import INITIAL_POSES
from marxbot_mj.fields import validate
from marxbot_mj.world import stations
from training.fit.config import TrainConfig
from training.net.config import check_network_fits_task

_COUNT = {"low": 1, "what": "a positive integer"}
_SEED = {"low": 0, "what": "a non-negative integer"}


@dataclass(frozen=True)
class EvaluateConfig:
    runs: int = field(
        default=2000, metadata={"help": "closed-loop runs from unseen starts", **_COUNT}
    )
    seed: int = field(
        default=1,
        metadata={"help": "seed of the starts (not the training data's 0: unseen)", **_SEED},
    )
    station: str | None = field(
        default=None,
        metadata={"help": "default: the station the network was trained on",
                  "choices": stations.names},
    )  # fmt: skip
    initial_poses: str = field(
        default="uniform",
        metadata={"help": "where the runs start", "choices": INITIAL_POSES,
                  "what": "initial poses"},
    )  # fmt: skip
    demos: bool = field(
        default=True,
        metadata={"help": "also drive from the paper's demo starts, for the trajectory figures"},
    )
    rerun: bool = field(default=False, metadata={"help": "write rerun recordings of a few runs"})
    figures: bool = field(default=True, metadata={"help": "draw the comparison figures (PNG)"})
    substeps: int | None = field(
        default=None,
        metadata={"help": "physics steps per 0.1 s control step; default: the training data's "
                  "(docs/SUBSTEPS.md)", **_COUNT},
    )  # fmt: skip

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger (Ross et al. 2011): rounds of rollouts of the current learner mixed with the
    expert (the expert's command with probability beta), every visited state labelled by the
    expert, all rounds' data aggregated, a network trained on them after each round."""

    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data_runs: int = field(
        default=2000, metadata={"help": "expert runs of round 0 (paper)", **_COUNT}
    )
    data_seed: int = field(default=0, metadata={"help": "seed of round 0's expert runs", **_SEED})
    rounds: int = field(default=4, metadata={"help": "DAgger rounds after round 0", "low": 0})
    runs_per_round: int = field(
        default=1000, metadata={"help": "mixture runs in each round", **_COUNT}
    )
    beta: float = field(
        default=0.5,
        metadata={"help": "round 1's probability of the expert's command", "low": 0, "high": 1,
                  "what": "a probability"},
    )  # fmt: skip
    beta_decay: float = field(
        default=0.5,
        metadata={"help": "beta of round k = beta * beta_decay^(k - 1)", "low": 0, "high": 1,
                  "what": "a number"},
    )  # fmt: skip
    warm_start: bool = field(
        default=False,
        metadata={"help": "start each round's training from the last round's network (else "
                  "afresh)"},
    )  # fmt: skip
    eval_runs: int = field(
        default=500, metadata={"help": "closed-loop runs measured after each round", **_COUNT}
    )
    eval_seed: int = field(
        default=2,
        metadata={"help": "seed of those runs (not a training seed: unseen starts)", **_SEED},
    )

    def __post_init__(self) -> None:
        validate(self)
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
