"""`marxbot-mj`: the experiment runner's command line.

Building the parser imports `training.train`, and so torch (about 1 s); the simulation package
`marxbot_mj` itself never imports torch.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from training.argtypes import non_negative_int, positive_int


def _add_generate(sub: argparse._SubParsersAction) -> None:
    from marxbot_mj.generate import INITIAL_POSES

    p = sub.add_parser("generate", help="roll out the expert into a dataset")
    p.add_argument("--task", default="fixed_goal", choices=["fixed_goal", "ring_goal"])
    p.add_argument("--station", default="mono", choices=["mono", "poly"])
    p.add_argument(
        "--runs", type=positive_int, default=None, help="default 2000 (demo poses: their count)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument(
        "--out", required=True, help="dataset folder (resumed if it holds a partial one)"
    )
    p.add_argument("--initial-poses", default="uniform", choices=INITIAL_POSES)
    p.add_argument("--threads", type=non_negative_int, default=0, help="0: all cores")
    p.add_argument(
        "--expert",
        default="clearance",
        choices=["paper", "clearance"],
        help="the paper's law, or ours that keeps clear of the station (docs/EXPERT.md)",
    )
    p.add_argument(
        "--wheel-noise", type=float, default=0.0, help="multiplicative, e.g. 0.02 (Enki)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace a dataset made with another config"
    )
    p.add_argument("--rerun", action="store_true", help="also write rerun recordings of some runs")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=_generate)


def _generate(args: argparse.Namespace) -> int:
    from marxbot_mj.generate import DEMO_POSES, GenerateConfig, expert_config, generate

    runs = args.runs
    if runs is None:
        runs = len(DEMO_POSES[args.initial_poses]) if args.initial_poses in DEMO_POSES else 2000
    config = GenerateConfig(
        task=args.task,
        station=args.station,
        runs=runs,
        seed=args.seed,
        initial_poses=args.initial_poses,
        expert=expert_config(args.expert, args.task),
        wheel_noise=args.wheel_noise,
    )
    summary = generate(config, args.out, threads=args.threads, overwrite=args.overwrite)
    if not args.no_figures:
        from marxbot_mj.plots import plot_dataset

        summary["figures"] = [str(p) for p in plot_dataset(args.out)]
    if args.rerun:
        from marxbot_mj.recording import record_dataset

        summary["recordings"] = [str(p) for p in record_dataset(args.out)]
    _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    steps = summary["steps_to_goal"]
    print(
        f"{summary['runs']} runs, {summary['samples']} samples; "
        f"reached {summary['reached_fraction']:.2%}"
        f"; steps to goal median {steps['median']}, max {steps['max']}; touched the station "
        f"{summary['station_contact_fraction']:.2%}; {summary['wall_seconds']} s "
        f"({summary['control_steps_per_s']} control steps/s)"
    )
    for key in ("figures", "recordings"):
        if summary.get(key):
            print(f"{key}: {Path(summary[key][0]).parent}/ ({len(summary[key])} files)")


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="speed benchmarks that print figures")
    bench = p.add_subparsers(dest="bench", required=True)
    physics = bench.add_parser("physics", help="bare mj_step, scans and dm_env control steps/s")
    physics.add_argument("--json", default=None)
    physics.set_defaults(func=_bench_physics)
    gen = bench.add_parser("generate", help="dataset generation vs bare batched physics")
    gen.add_argument("--runs", type=positive_int, default=2000)
    gen.add_argument("--threads", type=non_negative_int, default=0)
    gen.add_argument("--repeat", type=positive_int, default=3, help="rounds; the median is kept")
    gen.add_argument("--json", default=None)
    gen.set_defaults(func=_bench_generate)
    train = bench.add_parser("train", help="training samples/s and FLOP/s vs matmul FLOP/s")
    train.add_argument("--json", default=None)
    train.set_defaults(func=_bench_train)


def _write_json(path: str | None, result: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {path}")


def _bench_physics(args: argparse.Namespace) -> int:
    from marxbot_mj.bench import bench_physics

    _write_json(args.json, bench_physics())
    return 0


def _bench_generate(args: argparse.Namespace) -> int:
    from marxbot_mj.bench import bench_generate

    _write_json(args.json, bench_generate(runs=args.runs, threads=args.threads, repeat=args.repeat))
    return 0


def _bench_train(args: argparse.Namespace) -> int:
    from training.bench import bench_train

    bench_train(json_path=args.json)
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from training import train

    p = sub.add_parser("train", help="train a network on a dataset")
    train.add_arguments(p)
    p.set_defaults(func=train.main)


def build_parser() -> argparse.ArgumentParser:
    from training import evaluate, experiment, view

    parser = argparse.ArgumentParser(
        prog="marxbot-mj",
        description="Learning relative interactions through imitation, in MuJoCo.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_train(sub)
    evaluate.register(sub)
    experiment.register(sub)
    view.register(sub)
    _add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Nothing here renders: without this, dm_control probes GLFW and warns that DISPLAY is unset.
    os.environ.setdefault("MUJOCO_GL", "disable")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(
            "\ninterrupted: everything completed so far is kept; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        print(f"marxbot-mj {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
