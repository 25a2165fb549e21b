"""What was tried towards Task 1 at the expert's level (the expert-level issue, item 1): the
development evaluations, one JSON, and the table of docs/results/expert-level/README.md.

    python tools/expert_level.py --entry "cnn, 2000 runs=logs/ens/cnn-seed0-dev" ... \\
        --json docs/results/expert-level/development-4242.json
    python tools/expert_level.py --table docs/results/expert-level/development-4242.json

Each entry names an evaluation folder (`marxbot-mj evaluate`, on a development seed: these
figures chose what to try next, so they are development figures) and what it was; the record
keeps, per entry, the networks' training data and seeds (from their checkpoints), docking,
strict, contact, success by tolerance and the final errors' tails.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TOLERANCES = ("1 mm, 0.5°", "2 mm, 1°", "5 mm, 2°")


def entry(what: str, evaluation: Path) -> dict:
    from training.net.checkpoint import load_checkpoint
    from training.stages.mean_policy import member_paths

    metrics = json.loads((evaluation / "metrics.json").read_text())
    infos = [load_checkpoint(p).info for p in member_paths(metrics["checkpoint"])]
    learned = metrics["learned"]
    return {
        "what": what,
        "station": metrics["station"],
        "networks": len(infos),
        "training_seeds": [i["train"]["seed"] for i in infos],
        "demonstration_runs": [i["dataset"]["config"]["runs"] for i in infos],
        "success_docking": learned["success_docking"],
        "success_strict": learned["success_strict"],
        "station_contact_fraction": learned["station_contact_fraction"],
        "success_by_tolerance": {t: learned["success_by_tolerance"][t] for t in TOLERANCES},
        "final_position_error_p90_m": learned["final_position_error_m"]["p90"],
        "final_heading_error_p90_rad": learned["final_heading_error_rad"]["p90"],
        "expert_strict": metrics["expert"]["success_strict"],
        "evaluation_seed": metrics["config"]["seed"],
        "evaluation_runs": metrics["config"]["runs"],
        "evaluation": str(evaluation),
        "evaluation_provenance": metrics["provenance"],
    }


def table(path: Path) -> str:
    record = json.loads(path.read_text())
    rows = ["| what | station | networks (seeds) | demonstrations | docking | strict | 2 mm, 1° "
            "| 5 mm, 2° | final heading p90 | contact |",
            "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in record["entries"]:
        seeds = ", ".join(map(str, e["training_seeds"]))
        runs = " + ".join(sorted({f"{r}" for r in e["demonstration_runs"]}))
        tol = e["success_by_tolerance"]
        heading = math.degrees(e["final_heading_error_p90_rad"])
        rows.append(
            f"| {e['what']} | {e['station']} | {e['networks']} ({seeds}) | {runs} runs | "
            f"{e['success_docking']:.1%} | {e['success_strict']:.1%} | {tol['2 mm, 1°']:.1%} | "
            f"{tol['5 mm, 2°']:.1%} | {heading:.2f}° | "
            f"{e['station_contact_fraction']:.1%} |".replace("%", " %")
        )
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--entry", action="append", default=[], help="WHAT=EVALUATION_FOLDER")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--table", type=Path)
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return 0
    from marxbot_mj.data.provenance import provenance

    entries = [entry(*item.rsplit("=", 1)[:1], Path(item.rsplit("=", 1)[1])) for item in args.entry]
    record = {**provenance(),
              "command": " ".join(["python tools/expert_level.py", *sys.argv[1:]]),
              "role": "development", "entries": entries}  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2, ensure_ascii=False) + "\n")
    print(table(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
