"""The Task 1 presets' three-seed rerun on a report seed (the sources issue, item 2): one JSON per
preset from its seeds' evaluations, and the table of docs/results/presets-2026-12-25/README.md.

    python tools/presets_rerun.py --preset task1-poly=E0,E1,E2 --preset task1-mono=E0,E1,E2 \\
        --out docs/results/presets-2026-12-25
    python tools/presets_rerun.py --table docs/results/presets-2026-12-25

Each E is a `marxbot-mj evaluate` folder of one training seed's network, all on the same starts.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

KEYS = ("success_docking", "success_strict", "station_contact_fraction")


def preset_record(name: str, evaluations: list[Path]) -> dict:
    from marxbot_mj.data.provenance import provenance
    from training.net.checkpoint import checkpoint_path, load_checkpoint

    seeds = []
    for evaluation in evaluations:
        metrics = json.loads((evaluation / "metrics.json").read_text())
        weights = checkpoint_path(metrics["checkpoint"])
        info = load_checkpoint(weights).info
        seeds.append({
            "seed": info["train"]["seed"], **{k: metrics["learned"][k] for k in KEYS},
            "expert_docking": metrics["expert"]["success_docking"],
            "expert_strict": metrics["expert"]["success_strict"],
            "network": metrics["network"], "checkpoint": metrics["checkpoint"],
            "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
            "demonstration_runs": info["dataset"]["config"]["runs"],
            "data_seed": info["dataset"]["config"]["seed"],
            "evaluation_seed": metrics["config"]["seed"], "runs": metrics["config"]["runs"],
            "evaluation_provenance": metrics["provenance"],
        })  # fmt: skip
    starts = {(s["evaluation_seed"], s["runs"]) for s in seeds}
    if len(starts) != 1:
        raise SystemExit(f"{name}: the seeds were evaluated on other starts: {sorted(starts)}")
    return {
        "preset": name, "station": metrics["station"], "task": metrics["task"],
        **{k: statistics.fmean(s[k] for s in seeds) for k in KEYS},
        **{f"{k}_min": min(s[k] for s in seeds) for k in KEYS},
        **{f"{k}_max": max(s[k] for s in seeds) for k in KEYS},
        "report_seed": seeds[0]["evaluation_seed"], "runs": seeds[0]["runs"],
        "seeds": sorted(seeds, key=lambda s: s["seed"]),
        "provenance": {**provenance(),
                       "command": " ".join(["python tools/presets_rerun.py", *sys.argv[1:]])},
    }  # fmt: skip


def _pct(record: dict, key: str, digits: int = 1) -> str:
    low, high = record[f"{key}_min"], record[f"{key}_max"]
    f = f".{digits}%"
    return f"{record[key]:{f}} ({low:{f}}–{high:{f}})".replace("%", " %")


def table(folder: Path) -> str:
    rows = ["| preset | seeds | docking (min–max) | strict (min–max) | contact | the expert: "
            "docking / strict | runs | source |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for path in sorted(folder.glob("*.json")):
        r = json.loads(path.read_text())
        expert = r["seeds"][0]
        rows.append(
            f"| {r['preset']} | {len(r['seeds'])} | {_pct(r, 'success_docking')} | "
            f"{_pct(r, 'success_strict')} | {_pct(r, 'station_contact_fraction', 2)} | "
            f"{100 * expert['expert_docking']:.1f} % / {100 * expert['expert_strict']:.1f} % | "
            f"{r['runs']} of seed {r['report_seed']} | [{path.name}]({path.name}) |"
        )
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", action="append", default=[], help="NAME=EVAL,EVAL,EVAL")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--table", type=Path)
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for item in args.preset:
        name, _, folders = item.partition("=")
        record = preset_record(name, [Path(f) for f in folders.split(",")])
        (args.out / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
    print(table(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
