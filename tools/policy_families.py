"""The policy families side by side (issue 35, item 3): one JSON per family and task from the
trained seeds' closed-loop evaluations, and the table of docs/results/policy-families/README.md.

    python tools/policy_families.py --runs logs/families --out docs/results/policy-families
    python tools/policy_families.py --table docs/results/policy-families   # print the table
    python tools/policy_families.py --ensemble logs/families/ensemble-cnn-eval \
        --out docs/results/policy-families   # an ensemble of one family's seeds

`--runs` holds, per family F and training seed S, `F-seedS/` (the `marxbot-mj train` run),
`F-seedS-eval/metrics.json` (`marxbot-mj evaluate` on the report seed) and `times.tsv` (family,
seed, start, trained, evaluated: Unix seconds) written by the script that ran them
(docs/results/policy-families/README.md gives its commands). Decision latency: one run's
decision through the policy object as the runner calls it (batch 1, one torch thread), 1000
decisions after 100 of warm-up on a real scan, consecutive steps of one run (so a family with
memory pays for its state).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TASK, STATION = "fixed_goal", "poly"
WARMUP, DECISIONS = 100, 1000
WEIGHTS = ROOT / "models" / "families"  # pretrained controllers live under models/ (≤ 5 MiB)
KEYS = ("success_docking", "success_strict", "station_contact_fraction")


def _latency(checkpoint: Path | list[Path]) -> dict[str, float]:
    import torch

    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.runner.generate import GenerateConfig, generate
    from marxbot_mj.runner.rollout import BatchObservation
    from training.stages.policy import NetworkPolicy

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        generate(GenerateConfig(EpisodeConfig(task=TASK, station=STATION), runs=1, seed=5),
                 Path(tmp) / "d", progress=False)  # fmt: skip
        steps = Dataset.open(Path(tmp) / "d").steps(keys=["scan_distance", "scan_colour"])
    row = len(steps["scan_distance"]) // 2
    if isinstance(checkpoint, list):  # an ensemble's members
        from training.stages.mean_policy import MeanPolicy

        policy = MeanPolicy.from_checkpoints(checkpoint)
    else:
        policy = NetworkPolicy.from_checkpoint(checkpoint)
    policy.reset(1)

    def observation(step: int) -> BatchObservation:
        return BatchObservation(
            scan_distance=steps["scan_distance"][row : row + 1],
            scan_colour=steps["scan_colour"][row : row + 1],
            goal=np.zeros((1, 4), np.float32), robot_pose=np.zeros((1, 3)),
            goal_pose=np.zeros((1, 3)), active=np.ones(1, bool),
            expert_command=np.zeros((1, 2)), run=np.zeros(1, np.int64),
            step=np.array([step]),
        )  # fmt: skip

    seconds = []
    for step in range(WARMUP + DECISIONS):
        obs = observation(step)
        start = time.perf_counter()
        policy(obs)
        if step >= WARMUP:
            seconds.append(time.perf_counter() - start)
    ms = np.array(seconds) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3)}  # fmt: skip


def _costs(checkpoint: Path) -> dict[str, int]:
    from training.net.build import forward_macs, parameter_count
    from training.stages.policy import NetworkPolicy

    policy = NetworkPolicy.from_checkpoint(checkpoint)
    macs = sum(forward_macs(policy.model.config).values())
    return {"parameters": parameter_count(policy.model), "flops_per_decision": 2 * macs}


def _weights(run: Path, out: Path) -> dict[str, str]:
    """The run's best weights alone (as a release keeps them: ~1 MB, no optimiser state) in
    `out`, so that the next comparison is an evaluation; returns its path and SHA-256."""
    import hashlib

    from training.stages.release import save_best_weights

    save_best_weights(run, out)
    return {"weights": out.name, "weights_sha256": hashlib.sha256(out.read_bytes()).hexdigest()}


def _spread(values: list[float]) -> dict[str, float]:
    return {"mean": round(statistics.fmean(values), 4), "min": round(min(values), 4),
            "max": round(max(values), 4),
            "sd": round(statistics.stdev(values), 4) if len(values) > 1 else 0.0}  # fmt: skip


def family_record(runs: Path, family: str, times: dict, out: Path) -> dict:
    """The JSON of one family: per seed and mean / spread over its training seeds."""
    from marxbot_mj.data.provenance import provenance

    seeds = sorted(s for f, s in times if f == family)
    per_seed, metrics = [], None
    for seed in seeds:
        metrics = json.loads((runs / f"{family}-seed{seed}-eval" / "metrics.json").read_text())
        start, trained, evaluated = times[family, seed]
        per_seed.append({
            "seed": seed, **{k: metrics["learned"][k] for k in KEYS},
            "training_seconds": round(trained - start, 1),
            "evaluation_seconds": round(evaluated - trained, 1), "network": metrics["network"],
            **_weights(runs / f"{family}-seed{seed}",
                       WEIGHTS / f"{family}-seed{seed}.safetensors"),
        })  # fmt: skip
    first = runs / f"{family}-seed{seeds[0]}"
    config = json.loads((first / "config.json").read_text())
    record = {
        "policy": family, "task": TASK, "station": STATION,
        **{k: statistics.fmean(r[k] for r in per_seed) for k in KEYS},
        "spread": {k: _spread([r[k] for r in per_seed]) for k in (*KEYS, "training_seconds")},
        "training_seconds": statistics.fmean(r["training_seconds"] for r in per_seed),
        "decision_latency_batch1_one_thread": _latency(first),
        **_costs(first),
        "seeds": per_seed, "report_seed": metrics["config"]["seed"],
        "runs": metrics["config"]["runs"], "model": config.get("model"),
        "expert": metrics["expert"]["success_docking"],
        "evaluation_provenance": metrics["provenance"],
        "provenance": provenance(),
    }  # fmt: skip
    return record


def ensemble_record(evaluation: Path, family: str) -> dict:
    """The JSON of one ensemble: the mean command of `family`'s networks (their weights in
    models/families/), evaluated in `evaluation` on the report seed; one measurement, so no
    spread. Its training time and costs are its members' summed."""
    from marxbot_mj.data.provenance import provenance
    from training.stages.mean_policy import member_paths

    metrics = json.loads((evaluation / "metrics.json").read_text())
    members = [ROOT / p if not Path(p).is_absolute() else Path(p)
               for p in member_paths(metrics["checkpoint"])]  # fmt: skip
    kin = json.loads((ROOT / "docs/results/policy-families" /
                      f"{family}-{TASK}-{STATION}.json").read_text())  # fmt: skip
    by_weights = {r["weights"]: r for r in kin["seeds"]}
    seeds = [by_weights[m.name] for m in members]
    costs = [_costs(m) for m in members]
    return {
        "policy": f"ensemble of {len(members)} {family}",
        "task": TASK, "station": STATION, "ensemble_of": [m.name for m in members],
        **{k: metrics["learned"][k] for k in KEYS},
        "spread": None,  # one ensemble of the family's seeds: no training-seed spread
        "training_seconds": sum(r["training_seconds"] for r in seeds),
        "decision_latency_batch1_one_thread": _latency(members),
        "parameters": sum(c["parameters"] for c in costs),
        "flops_per_decision": sum(c["flops_per_decision"] for c in costs),
        "network": metrics["network"], "report_seed": metrics["config"]["seed"],
        "runs": metrics["config"]["runs"], "expert": metrics["expert"]["success_docking"],
        "evaluation_provenance": metrics["provenance"],
        "provenance": provenance(),
    }  # fmt: skip


def _pct(record: dict, key: str) -> str:
    """Mean (min–max over the training seeds), in %; an ensemble's one figure."""
    if record["spread"] is None:
        return f"{record[key]:.1%} (one ensemble)".replace("%", " %")
    s = record["spread"][key]
    return f"{record[key]:.1%} ({s['min']:.1%}–{s['max']:.1%})".replace("%", " %")


def table(folder: Path) -> str:
    """The README's table, made from the family JSON in `folder`."""
    rows = [
        "| policy | docking (2 cm, 5°) | strict (1 mm, 0.5°) | contact | training | decision "
        "latency p50 / p99 | parameters | FLOPs / decision | source |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for path in sorted(folder.glob("*.json")):
        r = json.loads(path.read_text())
        lat = r["decision_latency_batch1_one_thread"]
        rows.append(
            f"| {r['policy']} | {_pct(r, 'success_docking')} | {_pct(r, 'success_strict')} | "
            f"{_pct(r, 'station_contact_fraction')} | {r['training_seconds'] / 60:.1f} min | "
            f"{lat['p50_ms']:.2f} / {lat['p99_ms']:.2f} ms | {r['parameters']:,} | "
            f"{r['flops_per_decision'] / 1e6:.1f} M | [{path.name}]({path.name}) |"
        )
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, help="the trained and evaluated seeds")
    parser.add_argument("--out", type=Path, help="write one JSON per family here")
    parser.add_argument("--table", type=Path, help="print the table of this folder's JSON")
    parser.add_argument("--ensemble", type=Path, help="an ensemble's evaluation (--model A,B,C "
                        "of one family's weights): write its JSON into --out alone")  # fmt: skip
    parser.add_argument("--family", default="cnn", help="the ensemble's members' family")
    args = parser.parse_args()
    if args.ensemble and args.out:
        record = ensemble_record(args.ensemble, args.family)
        path = args.out / f"ensemble-{args.family}-{TASK}-{STATION}.json"
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {path}")
        print(table(args.out))
        return 0
    if args.table:
        print(table(args.table))
        return 0
    if not (args.runs and args.out):
        parser.error("give --runs and --out (or --table)")
    with open(args.runs / "times.tsv") as f:
        times = {(r[0], int(r[1])): tuple(map(float, r[2:5])) for r in csv.reader(f, delimiter="\t")
                 if not r[0].startswith("FAIL")}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    for family in sorted({f for f, _ in times}):
        record = family_record(args.runs, family, times, args.out)
        path = args.out / f"{family}-{TASK}-{STATION}.json"
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {path}")
    print(table(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
