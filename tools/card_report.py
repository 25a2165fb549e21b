"""Put a report-seed evaluation and a robustness matrix into a released controller's card.

    python tools/card_report.py models/task1-poly --eval logs/report/task1-poly \
        --robustness logs/robust/task1-poly --published docs/results/release-2026-12-25

The card's "## Closed loop" section is replaced by the evaluation's (its seed's role named
from docs/results/SEEDS.md), the earlier section kept below it under "Earlier measurement",
and a "## Robustness" section is added (no earlier section where the card was released from
this evaluation); the evaluation's metrics.json replaces the folder's.
Both JSON files are copied to PUBLISHED/NAME/, the committed sources of the card's numbers.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from training.stages.release import closed_loop_section, robustness_section


def _section(card: str, title: str) -> tuple[int, int]:
    start = card.index(f"\n## {title}\n") + 1
    end = card.find("\n## ", start + 1)
    return start, len(card) if end < 0 else end + 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--eval", type=Path, required=True)
    parser.add_argument("--robustness", type=Path, required=True)
    parser.add_argument("--published", type=Path, required=True)
    parser.add_argument("--seed-role", default="a report seed, fixed before this evaluation and "
                        "used for nothing else: docs/results/SEEDS.md")  # fmt: skip
    args = parser.parse_args()
    name = args.model.name
    metrics = json.loads((args.eval / "metrics.json").read_text())
    record = json.loads((args.robustness / "robustness.json").read_text())
    card = (args.model / "README.md").read_text()
    start, end = _section(card, "Closed loop")
    earlier = card[start:end].replace("## Closed loop", "## Earlier measurement", 1)
    earlier = earlier.replace("(a seed used for nothing else)", "(seed 7, since found to be a "
                              "development seed: docs/results/SEEDS.md)")  # fmt: skip
    released = json.loads((args.model / "metrics.json").read_text())
    if released.get("config") == metrics.get("config") and released.get("network") == metrics.get(
        "network"
    ):  # released from this very evaluation: nothing earlier to keep
        earlier = ""
    if "## Robustness" in card:  # run again: replace what an earlier run added
        r_start, r_end = _section(card, "Robustness")
        card = card[:r_start] + card[r_end:]
        start, end = _section(card, "Closed loop")
        earlier = ""
    new = closed_loop_section(metrics, name, args.seed_role) + "\n" + robustness_section(record)
    card = card[:start] + new + "\n" + earlier + card[end:]
    (args.model / "README.md").write_text(card)
    (args.model / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    out = args.published / name
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy(args.eval / "metrics.json", out / "metrics.json")
    shutil.copy(args.robustness / "robustness.json", out / "robustness.json")
    print(f"{args.model / 'README.md'} updated; sources in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
