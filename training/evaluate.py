"""Closed-loop evaluation: the learned network drives the robot, beside the expert from the same
starts, through the same batched runner (one batched forward pass per control step).

Output folder::

    OUT/expert/, OUT/learned/          run datasets (docs/DATASET.md) from the same initial poses
    OUT/demo-circle/{expert,learned}/  the paper's demo starts, for the trajectory figures
    OUT/demo-various/{expert,learned}/
    OUT/metrics.json                   closed-loop metrics, learned and expert rows
    OUT/figures/*.png, OUT/recordings/*.rrd
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from marxbot_mj.dataset import Dataset
from marxbot_mj.generate import DEMO_POSES, INITIAL_POSES, GenerateConfig, generate
from marxbot_mj.metrics import closed_loop_metrics
from training.argtypes import non_negative_int, positive_int


@dataclass(frozen=True)
class EvaluateConfig:
    runs: int = 2000
    seed: int = 1  # not the training data's seed 0: unseen starts
    station: str | None = None  # None: the station the network was trained on
    initial_poses: str = "uniform"
    demos: bool = True  # also the demo-circle and demo-various starts, for the figures
    rerun: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            raise ValueError(f"runs must be a positive integer, got {self.runs!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.initial_poses not in INITIAL_POSES:
            raise ValueError(
                f"unknown initial poses {self.initial_poses!r}: "
                f"choose one of {', '.join(INITIAL_POSES)}"
            )


def _run_pair(
    config: GenerateConfig, policy, name: str, out: Path, threads: int
) -> tuple[Path, Path]:
    expert_dir, learned_dir = out / "expert", out / "learned"
    generate(config, expert_dir, threads=threads, progress=True)
    generate(config, learned_dir, threads=threads, policy=policy, policy_name=name, progress=True)
    return expert_dir, learned_dir


def evaluate(
    checkpoint: str | Path,
    out: str | Path,
    config: EvaluateConfig = EvaluateConfig(),
    *,
    threads: int = 0,
) -> dict[str, Any]:
    """Drive `checkpoint`'s network from `config.runs` starts and the expert from the same; write
    metrics, figures and recordings into `out`; return the metrics. Finished parts are reused."""
    from training.checkpoint import checkpoint_path
    from training.policy import NetworkPolicy

    out = Path(out)
    policy = NetworkPolicy.from_checkpoint(checkpoint)
    trained_on = policy.info["dataset"]
    station = config.station or trained_on["station"]
    task = trained_on["task"]
    digest = hashlib.sha256(checkpoint_path(checkpoint).read_bytes()).hexdigest()[:12]
    name = f"network {digest}"
    base = dict(task=task, station=station, seed=config.seed)
    runs = (
        config.runs if config.initial_poses == "uniform" else len(DEMO_POSES[config.initial_poses])
    )
    main = GenerateConfig(runs=runs, initial_poses=config.initial_poses, **base)
    expert_dir, learned_dir = _run_pair(main, policy, name, out, threads)
    demo_dirs = {}
    if config.demos:
        for demo, poses in DEMO_POSES.items():
            demo_config = GenerateConfig(runs=len(poses), initial_poses=demo, **base)
            demo_dirs[demo] = _run_pair(demo_config, policy, name, out / demo, threads)

    expert, learned = Dataset.open(expert_dir), Dataset.open(learned_dir)
    metrics = {
        "checkpoint": str(checkpoint),
        "network": digest,
        "task": task,
        "station": station,
        "trained_on_station": trained_on["station"],
        "config": asdict(config),
        "learned": closed_loop_metrics(learned, reference=expert),
        "expert": closed_loop_metrics(expert, reference=expert),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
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


def format_metrics(metrics: dict[str, Any]) -> str:
    rows = []
    for who in ("learned", "expert"):
        m = metrics[who]
        pos, head = m["final_position_error_m"], m["final_heading_error_rad"]
        scores = m["command_vs_expert_along_own_trajectory"]
        rows.append(
            f"{who:8s} success {m['success_strict']:6.1%} strict (1 mm, 0.5°), "
            f"{m['success_docking']:6.1%} docking (2 cm, 5°); final error median "
            f"{pos['median'] * 100:.1f} cm / {head['median']:.3f} rad "
            f"(p90 {pos['p90'] * 100:.1f} cm); "
            f"touched station {m['station_contact_fraction']:.1%}; R² vs expert along own "
            f"trajectory: linear {scores['r2_linear']:.3f}, angular {scores['r2_angular']:.3f}"
        )
    return "\n".join(rows)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="drive the learned controller in closed loop")
    p.add_argument("--model", required=True, help="checkpoint folder written by `train`")
    p.add_argument("--runs", type=positive_int, default=2000)
    p.add_argument("--seed", type=non_negative_int, default=1)
    p.add_argument(
        "--station",
        choices=["mono", "poly"],
        default=None,
        help="default: the station the network was trained on",
    )
    p.add_argument("--initial-poses", choices=INITIAL_POSES, default="uniform")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=non_negative_int, default=0)
    p.add_argument("--rerun", action="store_true", help="write rerun recordings of a few runs")
    p.add_argument("--no-demos", action="store_true", help="skip the demo-start runs")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    config = EvaluateConfig(
        runs=args.runs,
        seed=args.seed,
        station=args.station,
        initial_poses=args.initial_poses,
        demos=not args.no_demos,
        rerun=args.rerun,
    )
    metrics = evaluate(args.model, args.out, config, threads=args.threads)
    print(format_metrics(metrics))
    print(f"metrics: {Path(args.out) / 'metrics.json'}; figures: {Path(args.out) / 'figures'}/")
    if metrics.get("recordings"):
        print(f"recordings: {Path(args.out) / 'recordings'}/ (open with `marxbot-mj view FILE`)")
    return 0
