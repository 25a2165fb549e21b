"""`marxbot-mj dagger`: DAgger rounds — the learner drives (mixed with the expert), the expert
labels every state it visits, the rounds' data are aggregated and a network is trained on them.

Output folder::

    OUT/dagger.json                 the config and, per finished round, its figures
    OUT/round_K/data/               round K's runs (round 0: the expert's, unless an existing
                                    dataset of them is given); each dataset's config names
                                    the policy that drove it
    OUT/round_K/train/              the network trained on rounds 0..K
    OUT/round_K/eval/               its closed loop on the evaluation starts
    OUT/figures/rounds.png          docking and strict success and median final error per round

Every stage is resumed or reused when run again, so a run interrupted at any point goes on from
there; a folder holding another DAgger config is refused.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from marxbot_mj.data.dataset import Dataset, DatasetError
from marxbot_mj.data.output import OutputKind, claim, write_json_atomic
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.expert import registry as experts
from marxbot_mj.runner.backend import Simulator
from marxbot_mj.runner.generate import generate
from marxbot_mj.runner.mixture import MixturePolicy
from training.fit.config import TrainConfig
from training.fit.train import train
from training.net.config import differing_keys
from training.stages.config import DaggerConfig, EvaluateConfig
from training.stages.evaluate import evaluate, network_digest
from training.stages.policy import NetworkPolicy

STATE_FILE = "dagger.json"


def _is_earlier_dagger(out: Path) -> bool:
    """A DAgger folder written before folders carried a manifest."""
    try:
        return json.loads((out / STATE_FILE).read_text()).get("format") == "marxbot-mj-dagger"
    except (OSError, ValueError, AttributeError):
        return False


DAGGER_RUN = OutputKind(
    "DAgger run", "dagger", (STATE_FILE, "round_*", "figures"), resumable=True,
    legacy=_is_earlier_dagger,
)  # fmt: skip


def _state(config: DaggerConfig, out: Path) -> dict[str, Any]:
    path = out / STATE_FILE
    if not path.exists():  # a folder of anything else was refused by the claim
        return {"format": "marxbot-mj-dagger", "config": config.to_dict(), "rounds": []}
    state = json.loads(path.read_text())
    asked = json.loads(json.dumps(config.to_dict()))
    stored = dict(state.get("config") or {})
    if "train" in stored:  # its own schema: compared as written now (schema 1 left keys out)
        stored["train"] = json.loads(json.dumps(TrainConfig.from_dict(stored["train"]).to_dict()))
    # The number of rounds may change: a round depends only on the rounds before it.
    differ = [key for key in differing_keys(stored, asked) if key != "rounds"]
    if differ:
        raise ValueError(
            f"{out} holds a DAgger run with another config ({', '.join(differ)} differ): "
            "choose another --out"
        )
    # dagger.json records the most rounds run; a smaller --rounds returns (and plots) fewer
    state["config"] = {**asked, "rounds": max(stored.get("rounds", 0), config.rounds)}
    return state


def _round_data(
    config: DaggerConfig,
    k: int,
    out: Path,
    previous: Path | None,
    sim: tuple[int, Simulator],
    round_zero: str | Path | None,
):
    """Round k's dataset: the expert's runs (k = 0), else the mixture's, labelled by the expert."""
    runs = config.data_runs if k == 0 else config.runs_per_round
    run_set = GenerateConfig(config.episode, runs=runs, seed=config.round_seed(k))
    data = out / f"round_{k}" / "data"
    threads, simulator = sim
    if k == 0:
        if round_zero is not None:  # read only: never written to
            data = Path(round_zero)
            _check_round_zero(data, run_set)
        else:
            generate(run_set, data, threads=threads, simulator=simulator)  # resumed, or reused
        return data, {"beta": 1.0, "policy": "expert"}
    beta = config.beta_of(k)
    name = f"dagger round {k}: expert with p={beta:g}, else network {network_digest(previous)}"
    if not _complete(data):
        learner = NetworkPolicy.from_checkpoint(previous)
        mixture = MixturePolicy(learner, beta, seed=config.round_seed(k))
        generate(
            run_set, data, threads=threads, policy=mixture, policy_name=name, simulator=simulator
        )
    return data, {"beta": beta, "policy": name, "learner": str(previous)}


def _labels_need_memory(config: DaggerConfig) -> bool:
    """Whether the network is taught commands that hang on the expert's memory: the labeller's,
    unless a pose network's control head is refitted near the goal (where the memory acts) to a
    memoryless expert's."""
    train = config.train
    refit = train.model.estimates_pose and train.control_epochs > 0
    control = train.control_expert
    memoryless = control != "recorded" and experts.get(control).memory is None
    return experts.get(config.episode.expert).memory is not None and not (refit and memoryless)


def _check_round_zero(path: Path, run_set: GenerateConfig) -> None:
    """A dataset given as round 0 must hold the expert runs round 0 would generate."""
    try:
        dataset = Dataset.open(path)
    except DatasetError as error:
        raise ValueError(f"round 0's dataset: {error}") from None
    asked = {**json.loads(json.dumps(run_set.to_dict())), "policy": "expert"}
    differ = differing_keys(dataset.config, asked)
    if dataset.attrs.get("expert_parameters") != run_set.episode.expert_parameters():
        differ.append("expert_parameters")
    if differ:
        raise ValueError(
            f"round 0's dataset {path} is not {run_set.runs} runs of seed {run_set.seed} by "
            f"the '{run_set.episode.expert}' expert (its {', '.join(differ)} differ): give a "
            "dataset of those runs (--data-runs, --data-seed) or leave it out"
        )
    if not dataset.complete:
        raise ValueError(
            f"round 0's dataset {path} is unfinished: finish it with `marxbot-mj generate` "
            "(its options, the same --out) or leave it out"
        )


def _complete(path: Path) -> bool:
    try:
        return Dataset.open(path).complete
    except DatasetError:
        return False


def run_dagger(
    config: DaggerConfig,
    out: str | Path,
    *,
    round_zero: str | Path | None = None,
    threads: int = 0,
    log: Callable = print,
    simulator: Simulator | None = None,
) -> dict[str, Any]:
    """Run (or resume) every round into `out`; returns the state written to OUT/dagger.json.
    `round_zero`: a dataset of round 0's expert runs made before (a folder of other runs is
    refused), instead of generating them into OUT/round_0/data. `simulator`: the backend every
    round's runs and evaluations are simulated on (default: MuJoCo on the CPU)."""
    out = Path(out)
    with claim(out, DAGGER_RUN) as output:
        state = _rounds(config, out, round_zero, (threads, simulator or Simulator()), log)
        output.finish()
    return state


def _rounds(
    config: DaggerConfig,
    out: Path,
    round_zero: str | Path | None,
    sim: tuple[int, Simulator],
    log: Callable,
) -> dict[str, Any]:
    state = _state(config, out)
    first = next((r for r in state["rounds"] if r["round"] == 0), None)
    own = out / "round_0" / "data"
    if round_zero is None and first and Path(first["data"]).resolve() != own.resolve():
        round_zero = first["data"]  # the dataset given when the run began
    if config.rounds and _labels_need_memory(config):
        why = experts.get(config.episode.expert).memory
        log(f"warning: the '{config.episode.expert}' expert's command depends on its memory "
            f"({why}), which relabelled states do not carry; DAgger with it collapsed in our "
            "runs (docs/TRAINING.md): consider --expert steady")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    datasets: list[Path] = []
    checkpoint: Path | None = None
    for k in range(config.rounds + 1):
        log(f"== DAgger round {k} of {config.rounds} (beta {config.beta_of(k):g}) ==")
        data, mixture = _round_data(config, k, out, checkpoint, sim, round_zero)
        datasets.append(data)
        warm = checkpoint if (config.warm_start and checkpoint is not None) else None
        checkpoint = train(config.train, datasets, out / f"round_{k}" / "train", init_from=warm)
        metrics = evaluate(
            checkpoint,
            out / f"round_{k}" / "eval",
            EvaluateConfig(
                runs=config.eval_runs, seed=config.eval_seed, demos=False, figures=False
            ),
            threads=sim[0],
            simulator=sim[1],
            perturbations=config.episode.perturbations,  # the rounds' world, as their data's
        )
        learned = metrics["learned"]
        row = {
            "round": k,
            **mixture,
            "data": str(data),
            "samples": Dataset.open(data).num_steps,
            "samples_aggregated": sum(Dataset.open(d).num_steps for d in datasets),
            "checkpoint": str(checkpoint),
            "success_docking": learned["success_docking"],
            "success_strict": learned["success_strict"],
            "final_position_error_m": learned["final_position_error_m"]["median"],
            "final_heading_error_rad": learned["final_heading_error_rad"]["median"],
            "station_contact_fraction": learned["station_contact_fraction"],
        }
        kept = [r for r in state["rounds"] if r["round"] != k]
        state["rounds"] = sorted([*kept, row], key=lambda r: r["round"])
        write_json_atomic(out / STATE_FILE, state)
        log(
            f"round {k}: docking {row['success_docking']:.1%}, strict {row['success_strict']:.1%}"
            f", median final error {row['final_position_error_m'] * 100:.2f} cm"
        )
    from training.fit.figures import plot_rounds

    asked = {**state, "rounds": [r for r in state["rounds"] if r["round"] <= config.rounds]}
    plot_rounds(asked["rounds"], out / "figures" / "rounds.png")
    return asked
