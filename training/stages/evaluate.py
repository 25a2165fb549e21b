"""Closed-loop evaluation: the learned network drives the robot, beside the expert from the same
starts, through the same batched runner (the network on fixed 64-row chunks each control step,
so a run ends the same whatever runs share its batch).

Output folder::

    OUT/expert/, OUT/learned/          run datasets (docs/DATASET.md) from the same initial poses
    OUT/demo-circle/{expert,learned}/  the paper's demo starts, for the trajectory figures
    OUT/demo-various/{expert,learned}/
    OUT/metrics.json                   closed-loop metrics, learned and expert rows
    OUT/figures/*.png, OUT/recordings/*.rrd
    OUT/manifest.json                  what the evaluation wrote (`data.output`)

Every run set is drawn and checked before the first run is simulated; finished run sets are
reused by the next run of the same command, so a failure after simulating keeps them.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path
from typing import Any

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.data.output import OutputKind, claim, write_json_atomic
from marxbot_mj.data.provenance import provenance
from marxbot_mj.episode.perturbations import Perturbations
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import DEMO_POSES, GenerateConfig, check_run_set
from marxbot_mj.metrics.closed_loop import closed_loop_metrics
from marxbot_mj.runner.backend import Simulator
from marxbot_mj.runner.generate import generate
from training.net.config import ModelConfig, check_network_fits_task
from training.stages.config import EvaluateConfig
from training.stages.presets import PAPER_CLOSED_LOOP

EVALUATION = OutputKind(
    "evaluation",
    "evaluate",
    ("expert", "learned", *DEMO_POSES, "metrics.json", "figures", "recordings"),
    resumable=True,  # finished run sets are reused
)


def _run_pair(
    config: GenerateConfig, policy, name: str, out: Path, sim: tuple[int, Simulator], which: str
) -> tuple[Path, Path]:
    """The expert's and the network's runs of one run set (`which`: main, demo-circle, ...),
    on `sim`: (threads, simulator)."""
    expert_dir, learned_dir = out / "expert", out / "learned"
    threads, simulator = sim
    generate(config, expert_dir, threads=threads, label=f"{which}: expert", simulator=simulator)
    short = name.split(" (")[0]
    generate(
        config, learned_dir, threads=threads, policy=policy, policy_name=name,
        label=f"{which}: {short}", simulator=simulator,
    )  # fmt: skip
    return expert_dir, learned_dir


def network_digest(checkpoint: str | Path) -> str:
    """What names a trained network in its evaluations: its checkpoint file's SHA-256, 12 hex."""
    from training.net.checkpoint import checkpoint_path

    return hashlib.sha256(checkpoint_path(checkpoint).read_bytes()).hexdigest()[:12]


def evaluate(
    checkpoint: str | Path,
    out: str | Path,
    config: EvaluateConfig | None = None,
    *,
    threads: int = 0,
    name: str | None = None,
    overwrite: bool = False,
    perturbations: Perturbations | None = None,
    simulator: Simulator | None = None,
) -> dict[str, Any]:
    """Drive `checkpoint`'s network from `config.runs` starts and the expert from the same; write
    metrics, figures and recordings into `out`; return the metrics. Finished parts are reused
    (`overwrite`: replace what an earlier evaluation wrote there instead). `name`: what to call
    the network in progress bars and recordings (default: its kind, e.g. 'maxpool+dropout').
    `perturbations`: the world the runs play in, in place of the training data's (None: as the
    data were made); metrics.json records those that are on. `simulator`: the backend (and
    device) both drive on (default: MuJoCo on the CPU), which metrics.json records."""
    config = config or EvaluateConfig()
    out = Path(out)
    with claim(out, EVALUATION, overwrite=overwrite) as output:
        sim = (threads, simulator or Simulator())
        metrics = _evaluate(checkpoint, out, config, sim, name, perturbations)
        output.finish()
    return metrics


def _evaluate(
    checkpoint: str | Path,
    out: Path,
    config: EvaluateConfig,
    sim: tuple[int, Simulator],
    name: str | None,
    perturbations: Perturbations | None,
) -> dict[str, Any]:
    from training.stages.mean_policy import MeanPolicy, ensemble_digest, member_paths
    from training.stages.policy import NetworkPolicy

    members = member_paths(checkpoint)
    if str(checkpoint).endswith(".onnx"):  # an exported controller (docs/ONNX.md)
        from training.stages.onnx_policy import OnnxPolicy

        policy = OnnxPolicy(checkpoint)
        digest = policy.digest  # the .onnx file's SHA-256, 12 hex
    elif len(members) > 1:  # an ensemble: --model A,B,C
        policy = MeanPolicy.from_checkpoints(members)
        digest = ensemble_digest([network_digest(p) for p in members])
        name = name or f"{policy.name} {ModelConfig.from_dict(policy.info['model']).name}"
    else:
        policy = NetworkPolicy.from_checkpoint(checkpoint)
        digest = network_digest(checkpoint)
    trained_on = policy.info["dataset"]
    station = config.station or trained_on["station"]
    task = trained_on["task"]
    check_network_fits_task(
        policy.is_goal_conditioned, task, f"the task {checkpoint} was trained on"
    )
    name = f"{name or ModelConfig.from_dict(policy.info['model']).name} ({digest})"
    # The episode the training data played (its scanner settings above all), at `station`.
    trained_episode = trained_on.get("episode", {})
    world = asdict(perturbations) if perturbations is not None else {}
    physics = {"substeps": config.substeps} if config.substeps is not None else {}
    episode = EpisodeConfig(
        **{**trained_episode, "task": task, "station": station, **world, **physics}
    )
    runs = (
        len(DEMO_POSES[config.initial_poses]) if config.initial_poses in DEMO_POSES else config.runs
    )
    main = GenerateConfig(episode, runs=runs, seed=config.seed, initial_poses=config.initial_poses)
    demos = {d: GenerateConfig(episode, len(p), config.seed, d) for d, p in DEMO_POSES.items()}
    for run_set in [main, *(demos.values() if config.demos else ())]:
        check_run_set(run_set)  # all drawn and checked before the first run is simulated
    expert_dir, learned_dir = _run_pair(main, policy, name, out, sim, "main")
    demo_dirs = {}
    if config.demos:
        for demo, demo_config in demos.items():
            demo_dirs[demo] = _run_pair(demo_config, policy, name, out / demo, sim, demo)

    try:
        about = (digest, task, station, trained_on, episode.perturbed())
        return _report(checkpoint, out, config, about, demo_dirs)
    except (ValueError, OSError) as error:  # the runs are committed: say how to go on
        kept = (
            f"every run set simulated so far is kept in {out}: run the same command again to go "
            "on from there"
        )
        if isinstance(error, OSError):
            message = f"{error.strerror or error} ({kept})"
            raise OSError(error.errno, message, error.filename) from error
        raise ValueError(f"{error} ({kept})") from error


def _report(checkpoint, out: Path, config: EvaluateConfig, about: tuple, demo_dirs: dict):
    """metrics.json, figures and recordings of the simulated run sets."""
    digest, task, station, trained_on, perturbed = about
    expert_dir, learned_dir = out / "expert", out / "learned"
    expert, learned = Dataset.open(expert_dir), Dataset.open(learned_dir)
    metrics = {
        "checkpoint": str(checkpoint),
        "network": digest,
        "task": task,
        "station": station,
        "trained_on_station": trained_on["station"],
        "config": asdict(config),
        "perturbations": perturbed,
        "simulation": learned.simulation,
        "provenance": provenance(),
        "learned": closed_loop_metrics(learned, reference=expert),
        "expert": closed_loop_metrics(expert, reference=expert),
    }
    write_json_atomic(out / "metrics.json", metrics)
    if config.figures:
        metrics["figures"] = [str(p) for p in _figures(out, expert_dir, learned_dir, demo_dirs)]
    if config.rerun:
        metrics["recordings"] = [
            str(p) for p in _recordings(out, expert_dir, learned_dir, demo_dirs)
        ]
    return metrics


def _figures(out: Path, expert_dir: Path, learned_dir: Path, demo_dirs: dict) -> list[Path]:
    from marxbot_mj.plots import plot_comparison

    figures = plot_comparison(expert_dir, learned_dir, out / "figures")
    for demo, (e, learned) in demo_dirs.items():
        figures += plot_comparison(e, learned, out / "figures" / demo)
    return figures


def _recordings(out: Path, expert_dir: Path, learned_dir: Path, demo_dirs: dict) -> list[Path]:
    """Representative learned runs (fastest, median, slowest, misses) beside the expert's, and
    the demo sets, each in one file."""
    from marxbot_mj.recording import record_dataset

    paths = record_dataset(learned_dir, out_dir=out / "recordings", compare_dir=expert_dir)
    for e, learned in demo_dirs.values():
        paths += record_dataset(learned, out_dir=out / "recordings", compare_dir=e)
    return paths


def headline(metrics: dict[str, Any], name: str = "learned") -> str:
    """One line: the learned controller's docking and strict success and median final error,
    beside the paper's closed-loop figure for the station (read off its figures)."""
    m = metrics["learned"]
    position, heading = (
        m["final_position_error_m"]["median"],
        m["final_heading_error_rad"]["median"],
    )
    paper = PAPER_CLOSED_LOOP.get((metrics.get("task"), metrics.get("station")))
    beside = (
        f"paper ({metrics['station']}): about {paper[0] * 100:g} cm / {paper[1]:g} rad, no success "
        "rate given"
        if paper
        else "the paper gives a trajectory figure for this task, no closed-loop number"
    )
    return (
        f"{name}: docking (2 cm, 5°) {m['success_docking']:.1%}, strict (1 mm, 0.5°) "
        f"{m['success_strict']:.1%}, median final error {position * 100:.2f} cm / "
        f"{heading:.3f} rad over {m['runs']} runs; {beside}"
    )


def format_metrics(metrics: dict[str, Any]) -> str:
    rows = []
    for who in ("learned", "expert"):
        m = metrics[who]
        pos, head = m["final_position_error_m"], m["final_heading_error_rad"]
        scores = m["command_vs_expert_along_own_trajectory"]
        rows.append(
            f"{who:8s} success {m['success_strict']:6.1%} strict (1 mm, 0.5°), "
            f"{m['success_docking']:6.1%} docking (2 cm, 5°); median final error "
            f"{pos['median'] * 100:.2f} cm / {head['median']:.3f} rad "
            f"(p90 {pos['p90'] * 100:.2f} cm); "
            f"touched station {m['station_contact_fraction']:.1%}; R² vs expert along own "
            f"trajectory: linear {scores['r2_linear']:.3f}, angular {scores['r2_angular']:.3f}"
        )
    return "\n".join([*rows, headline(metrics)])
