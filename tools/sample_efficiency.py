"""Docking and strict success against the number of expert-labelled samples (the expert-level
issue, item 4): one JSON and one figure per family and task, from the runs' evaluations.

    python tools/sample_efficiency.py --runs logs/sample --families logs/families \\
        --out docs/results/sample-efficiency
    python tools/sample_efficiency.py --table docs/results/sample-efficiency   # print the table

`--runs` holds, per demonstration-run count N and training seed S, `cnn-runsN-seedS/` (the
`marxbot-mj train` run; for N = 2000 the policy-families runs in `--families`, `cnn-seedS/`,
trained on the same recipe and data seed) and `cnn-runsN-seedS-eval/metrics.json` (`marxbot-mj
evaluate` on the report seed).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

KEYS = ("success_docking", "success_strict", "station_contact_fraction")
NAME = "task1-poly-cnn"


def _point(train_dir: Path, evaluation: Path) -> dict:
    run = json.loads((train_dir / "metrics.json").read_text())
    config = json.loads((train_dir / "config.json").read_text())
    metrics = json.loads((evaluation / "metrics.json").read_text())
    return {
        "runs": config["dataset"]["config"]["runs"],
        "samples": run["splits"]["train"]["samples"],  # expert-labelled states trained on
        "seed": config["train"]["seed"],
        **{k: metrics["learned"][k] for k in KEYS},
        "expert_docking": metrics["expert"]["success_docking"],
        "evaluation_seed": metrics["config"]["seed"],
        "evaluation_runs": metrics["config"]["runs"],
        "evaluation_provenance": metrics["provenance"],
    }


def record(runs: Path, families: Path, out: Path) -> dict:
    from marxbot_mj.data.provenance import provenance

    points = []
    for evaluation in sorted(runs.glob("cnn-runs*-seed*-eval")):
        n, seed = map(int, re.match(r"cnn-runs(\d+)-seed(\d+)-eval", evaluation.name).groups())
        train_dir = runs / f"cnn-runs{n}-seed{seed}"
        if not train_dir.is_dir():
            train_dir = families / f"cnn-seed{seed}"
        points.append(_point(train_dir, evaluation))
    points.sort(key=lambda p: (p["runs"], p["seed"]))
    by_runs: dict[int, list[dict]] = {}
    for p in points:
        by_runs.setdefault(p["runs"], []).append(p)
    curve = [
        {"runs": n, "samples": round(statistics.fmean(p["samples"] for p in ps)), "seeds": len(ps),
         **{k: statistics.fmean(p[k] for p in ps) for k in KEYS},
         **{f"{k}_min": min(p[k] for p in ps) for k in KEYS[:2]},
         **{f"{k}_max": max(p[k] for p in ps) for k in KEYS[:2]}}
        for n, ps in sorted(by_runs.items())
    ]  # fmt: skip
    result = {
        "policy": "cnn",
        "task": "fixed_goal",
        "station": "poly",
        "recipe": "maxpool, range as 1/m, colour from 0.5 m, near-goal weight 10 (no tuning)",
        "report_seed": points[0]["evaluation_seed"],
        "curve": curve,
        "points": points,
        "provenance": {**provenance(),
                       "command": " ".join(["python tools/sample_efficiency.py", *sys.argv[1:]])},
    }  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{NAME}.json").write_text(json.dumps(result, indent=2) + "\n")
    _figure(result, out / f"{NAME}.png")
    return result


def _figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    curve, points = result["curve"], result["points"]
    lines = (("success_docking", "docking (2 cm, 5°)", "tab:blue"),
             ("success_strict", "strict (1 mm, 0.5°)", "tab:orange"))  # fmt: skip
    for key, label, colour in lines:
        ax.plot([c["samples"] for c in curve], [100 * c[key] for c in curve], "-o",
                color=colour, label=f"{label}, mean of seeds")  # fmt: skip
        ax.scatter([p["samples"] for p in points], [100 * p[key] for p in points], s=10,
                   color=colour, alpha=0.5)  # fmt: skip
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks([c["samples"] for c in curve],
                  [f"{c['runs']}\n{c['samples'] / 1000:.0f}k" for c in curve])  # fmt: skip
    ax.set_xlabel("demonstration runs, and the expert-labelled samples trained on")
    ax.set_ylabel("closed-loop success (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"Task 1 poly, the default CNN: {result['points'][0]['evaluation_runs']} runs "
                 f"of seed {result['report_seed']}")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _spread(point: dict, key: str) -> str:
    low, high = 100 * point[f"{key}_min"], 100 * point[f"{key}_max"]
    return f"{100 * point[key]:.1f} % ({low:.1f}–{high:.1f})"


def table(folder: Path) -> str:
    result = json.loads((folder / f"{NAME}.json").read_text())
    rows = ["| demonstration runs | training samples | seeds | docking (min–max) "
            "| strict (min–max) | contact |", "|---|---|---|---|---|---|"]  # fmt: skip
    for c in result["curve"]:
        docking, strict = (_spread(c, k) for k in ("success_docking", "success_strict"))
        rows.append(f"| {c['runs']} | {c['samples']:,} | {c['seeds']} | {docking} | {strict} | "
                    f"{100 * c['station_contact_fraction']:.1f} % |")  # fmt: skip
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path)
    parser.add_argument("--families", type=Path, default=Path("logs/families"))
    parser.add_argument("--out", type=Path)
    parser.add_argument("--table", type=Path)
    args = parser.parse_args()
    if not args.table:
        record(args.runs, args.families, args.out)
    print(table(args.table or args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
