"""Experiment presets: the paper's four experiments, Task 2, and a quick end-to-end run."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from marxbot_mj.data.dataset import SPLIT_FRACTIONS
from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import DEMO_POSES
from training.fit.config import RECIPES, TrainConfig
from training.net.config import NETWORKS, ModelConfig, PoseNetConfig

DEFAULT_OUT = Path("logs/experiments")
DEFAULT_DATA = Path("logs/datasets")

# The paper's validation-set scores (docs/PAPER.md), "R²" = the original's squared correlation.
# The paper's R² (the original's squared correlation) per network, linear / angular. Its text
# gives the angular values of the three monochrome rows (0.54 -> 0.64 -> 0.58); the linear values
# and the polychrome row are the legends of its regression figures (the original repository's
# report/images/experiments/{1,2,3}/regression-validation*.png). It has no table of them.
PAPER_R2 = {
    "baseline": (0.997, 0.538),
    "maxpool+dropout": (0.995, 0.639),
    "maxpool+dropout smooth_l1": (0.987, 0.575),
    "maxpool+dropout poly": (0.967, 0.684),
}

# The labels those scores were measured on, as far as we can tell: the paper's Park–Kuipers law's
# wheel speeds before the ±0.30 m/s clamp (its networks output "wheel target speeds"; Enki
# clamped them). With these all four rows reach the paper's numbers; with the clamped command,
# whose linear speed the clamp ties to the turn, the monochrome rows' linear R² stays below
# theirs (docs/BENCHMARKS.md, "Training to the paper's quality").
PAPER_LABELS = {"expert": "paper", "target": RECIPES["paper"]["target"]}


# The paper's learned controllers in closed loop, Task 1 (read off its figures; no success rate
# was reported): median final position error (m) and heading error (rad) per station.
PAPER_CLOSED_LOOP = {("fixed_goal", "mono"): (0.04, 0.12), ("fixed_goal", "poly"): (0.015, 0.05)}


@dataclass(frozen=True)
class Training:
    """One network to train on one dataset (or by DAgger rounds) and evaluate in closed loop:
    the network, the episodes it learns from, and its own TrainConfig settings (`train`: loss,
    seed, ...; the preset gives the recipe, epochs and patience, `Preset.train_config`)."""

    name: str
    model: ModelConfig
    episode: EpisodeConfig = EpisodeConfig()
    train: Mapping[str, Any] = field(default_factory=dict)
    paper_key: str | None = None  # row of PAPER_R2 it reproduces
    dagger_rounds: int = 0  # > 0: DAgger rounds after round 0 (training.stages.dagger)

    def __post_init__(self) -> None:
        if self.model.goal_conditioned != tasks.get(self.episode.task).goal_conditioned:
            raise ValueError(
                f"{self.name}: the network must be goal-conditioned exactly where the goal varies "
                f"(task {self.episode.task}, goal_conditioned {self.model.goal_conditioned})"
            )
        unknown = sorted(set(self.train) - _OWN_SETTINGS)
        if unknown:
            raise ValueError(
                f"{self.name}: {unknown} are not TrainConfig settings of a training (the preset "
                f"sets the recipe, max_epochs and patience); choose from {sorted(_OWN_SETTINGS)}"
            )
        object.__setattr__(self, "train", dict(self.train))  # a copy, and picklable (ray)


# What a Training's `train` may set: TrainConfig's fields less those the preset or the network give.
_OWN_SETTINGS = {f.name for f in fields(TrainConfig)} - {
    "model",
    "recipe",
    "max_epochs",
    "patience",
}


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    trainings: tuple[Training, ...]
    data_runs: int = 2000  # paper
    eval_runs: int = 2000
    recipe: str = "ours"  # training.fit.config.RECIPES
    max_epochs: int | None = None  # None: the recipe's
    patience: int | None = None
    eval_seed: int = 7  # starts of the closed-loop runs: a seed used for nothing else
    rounds_eval_seed: int | None = None  # DAgger rounds' own checks; None: eval_seed + 1000
    demos: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)

    def train_config(self, training: Training) -> TrainConfig:
        """What `training` is trained with under this preset."""
        return TrainConfig(
            model=training.model,
            recipe=self.recipe,
            max_epochs=self.max_epochs,
            patience=self.patience,
            **training.train,
        )

    @property
    def rounds_check_seed(self) -> int:
        """The seed of the DAgger rounds' own closed-loop checks, apart from the final runs'."""
        return self.eval_seed + 1000 if self.rounds_eval_seed is None else self.rounds_eval_seed

    def minutes(self) -> float:
        """Expected wall minutes on the 2-core AMD EPYC VM, from the rates measured there
        (`RATES`), an estimate: other machines differ (a 2-core Xeon VM with AVX-512 was
        faster)."""
        from training.stages.config import DaggerConfig

        epochs = self.max_epochs or RECIPES[self.recipe]["max_epochs"]
        rounds = DaggerConfig()
        datasets = {t.episode for t in self.trainings}
        seconds = sum(self.data_runs / _expert_rate(e.expert) for e in datasets)
        for t in self.trainings:
            expert = _expert_rate(t.episode.expert)
            learned = RATES["learned_runs_per_s"][t.episode.task]
            network = "pose" if t.model.estimates_pose else t.model.arch
            per_round = rounds.runs_per_round
            runs = sum(self.data_runs + per_round * k for k in range(t.dagger_rounds + 1))
            samples = SPLIT_FRACTIONS[0] * RATES["steps_per_run"][t.episode.task] * runs
            seconds += epochs * samples / RATES["training_samples_per_s"][network]
            seconds += RATES["seconds_per_training"]
            # A round's mixed runs: the learner's last longer and the expert labels every step.
            seconds += t.dagger_rounds * (
                per_round / (expert / 2) + rounds.eval_runs * (1 / expert + 1 / learned)
            )
            demos = sum(map(len, DEMO_POSES.values())) if self.demos else 0
            seconds += (self.eval_runs + demos) * (1 / expert + 1 / learned)
            seconds += RATES["seconds_per_evaluation"]
        return seconds / 60


# Rates on the 2-core AMD EPYC VM (the neighbours' load varying), with the code of 2026-12-18
# (the presets' timings.json of 2026-12-23): a 2000-run dataset of the 'smooth' expert takes
# 30 s, of 'replanning' 367 s (2026-12-17); a max pooling training 280-285 s (12 epochs of 136 k
# samples), the quickstart's on 300 runs 50 s, its baseline 24 s; a Task 1 evaluation of
# 2000 + 17 starts 103-121 s, of 100 + 17 33-37 s, expert, figures and recordings included.
# The pose network's and Task 2's rates are of the code before the step was sped up on
# 2026-12-18 (a pose training then took 432-457 s: 16 epochs of 126 k samples and its control
# head's refit; not remeasured since).
RATES: dict[str, Any] = {
    "expert_runs_per_s": {"replanning": 5.4},  # the others: DEFAULT_EXPERT_RUNS_PER_S
    "training_samples_per_s": {"baseline": 17_000, "maxpool": 6_000, "pose": 4_500},
    "learned_runs_per_s": {"fixed_goal": 37, "ring_goal": 7},
    "steps_per_run": {"fixed_goal": 97, "ring_goal": 89},  # control steps of a dataset run
    "seconds_per_training": 10,  # beside its epochs: data loading, its report
    "seconds_per_evaluation": 30,  # beside its runs: figures and recordings
}
DEFAULT_EXPERT_RUNS_PER_S = 65


def _expert_rate(expert: str) -> float:
    return RATES["expert_runs_per_s"].get(expert, DEFAULT_EXPERT_RUNS_PER_S)


# The episodes of the paper's experiments.
MONO, POLY = EpisodeConfig(station="mono"), EpisodeConfig(station="poly")
RING_GOALS = EpisodeConfig(task="ring_goal", station="poly")


def _paper_rows() -> tuple[tuple[Training, ...], ...]:
    exp1 = (
        Training("baseline", NETWORKS["baseline"], paper_key="baseline"),
        Training("baseline+dropout", NETWORKS["baseline+dropout"]),
        Training("maxpool", NETWORKS["maxpool"]),
        Training("maxpool+dropout", NETWORKS["maxpool+dropout"], paper_key="maxpool+dropout"),
    )
    exp2 = (
        Training(
            "maxpool+dropout-smoothl1",
            NETWORKS["maxpool+dropout"],
            train={"loss": "smooth_l1"},
            paper_key="maxpool+dropout smooth_l1",
        ),
    )
    exp3 = (
        Training(
            "maxpool+dropout-poly",
            NETWORKS["maxpool+dropout"],
            POLY,
            paper_key="maxpool+dropout poly",
        ),
    )
    task2 = (Training("task2-goal-conditioned", NETWORKS["task2"], RING_GOALS),)
    return exp1, exp2, exp3, task2


_EXP1, _EXP2, _EXP3, _TASK2 = _paper_rows()


# Our controller: max pooling without dropout, seeing the range as 1/m (docs/TRAINING.md,
# "What limits strict success").
OURS = ModelConfig("maxpool", scan_input="inverse")
# Our Task 2 controller (docs/results/README.md, Task 2): it estimates the station's pose,
# learns from the replanning expert on turned scans, and drives on four turns' estimate.
_TASK2_OURS = {
    "model": PoseNetConfig(
        **{**asdict(OURS), "goal_join": "pose", "goal_conditioned": True}, estimate_turns=4
    ),
    "episode": replace(RING_GOALS, expert="replanning"),
    "train": {"turn_scans": True},
}


def _seeds(
    name: str,
    model: ModelConfig,
    episode: EpisodeConfig,
    train: Mapping[str, Any] | None = None,
    **kwargs,
) -> tuple[Training, ...]:
    """Three trainings that differ only in their training seed."""
    train = train or {}
    return tuple(
        Training(f"{name}-seed{s}", model, episode, {**train, "seed": s}, **kwargs)
        for s in range(3)
    )


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "task1-exp1",
            "Task 1, monochrome: baseline and max pooling, with and without dropout (MSE)",
            _EXP1,
        ),
        Preset(
            "task1-exp2", "Task 1, monochrome: max pooling + dropout with the Smooth L1 loss", _EXP2
        ),
        Preset("task1-exp3", "Task 1, polychrome station: max pooling + dropout (MSE)", _EXP3),
        Preset("task2", "Task 2, ring goals, polychrome: the goal-conditioned network", _TASK2),
        Preset(
            "paper",
            "All of the paper's experiments: task1-exp1, -exp2, -exp3 and task2",
            _EXP1 + _EXP2 + _EXP3 + _TASK2,
        ),
        Preset(
            "task1-poly",
            "Our Task 1 controller, polychrome: max pooling, no dropout, range as 1/m, colour "
            "from 0.5 m, near-goal weight 10, three seeds",
            _seeds(
                "maxpool-poly",
                replace(OURS, colour_from=0.5),
                POLY,
                {"near_goal_weight": 10.0},
            ),
        ),
        Preset(
            "task1-mono",
            "Our Task 1 controller, monochrome: max pooling, no dropout, range as 1/m, three seeds",
            _seeds("maxpool-mono", OURS, MONO),
        ),
        Preset(
            "dagger-poly",
            "DAgger, polychrome: three rounds after the 'steady' expert's data, three seeds",
            _seeds("dagger-poly", OURS, replace(POLY, expert="steady"), dagger_rounds=3),
        ),
        Preset(
            "dagger-mono",
            "DAgger, monochrome: three rounds after the 'steady' expert's data, three seeds",
            _seeds("dagger-mono", OURS, replace(MONO, expert="steady"), dagger_rounds=3),
        ),
        Preset(
            "task2-poly",
            "Our Task 2 controller: max pooling that estimates the station's pose (goal joined "
            "there), range as 1/m, 16 epochs on turned scans, driving on its estimate of four "
            "quarter-turned ones, the replanning expert's runs, its control head refitted to "
            "the 'aligning' expert, three seeds",
            _seeds("pose-poly", **_TASK2_OURS),
            max_epochs=16,
        ),
        Preset(
            "task2-poly-dagger",
            "Our Task 2 controller, then DAgger: task2-poly's networks (round 0), then two "
            "rounds of 1000 runs of the network mixed with the replanning expert (beta 0.5, "
            "then 0.25), every state relabelled by the expert, all rounds aggregated, trained "
            "afresh; three seeds",
            _seeds("dagger-pose-poly", **_TASK2_OURS, dagger_rounds=2),
            max_epochs=16,
            rounds_eval_seed=11,  # the seed Task 2's choices were made on, not the final one
        ),
        Preset(
            "quickstart",
            "The whole pipeline on small settings: the paper's baseline and our controller",
            (
                Training("baseline", NETWORKS["baseline"], paper_key="baseline"),
                Training("maxpool-poly", OURS, POLY),
            ),
            data_runs=300,
            eval_runs=100,
            notes=(
                "300 training runs instead of 2000 and 100 closed-loop runs instead of 2000: "
                "numbers are indicative only",
            ),
        ),
    )
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(
            f"unknown experiment {name!r}: choose one of {', '.join(PRESETS)} (see --list)"
        )
    return PRESETS[name]
