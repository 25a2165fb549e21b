"""The README's results and timings tables, made from the committed JSON they quote.

    python tools/published.py          # prints both tables (paste them into README.md)

`tests/test_published.py` makes them again and fails where README.md says otherwise, so a
number there cannot drift from its source.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RELEASE = "docs/results/release-2026-12-25"
# What the paper says of each (its closed-loop figures only, read off by us: docs/PAPER.md).
PAPER = {
    "task1-poly": "no rate; ends ≈ 1.5 cm / 0.05 rad off (read off its figure)",
    "task1-mono": "no rate; ends ≈ 4 cm / 0.12 rad off (read off its figure)",
    "task2-poly": "a trajectory figure, no number",
}


def _pct(x: float) -> str:
    """One decimal, two where one would round a miss away (99.95 % is not 100.0 %)."""
    return f"{100 * x:.2f} %" if x < 1 and round(100 * x, 1) == 100 else f"{100 * x:.1f} %"


def results_table(root: Path = ROOT) -> str:
    lines = [
        "| controller | docking (2 cm, 5°) | strict (1 mm, 0.5°) | touched the station | "
        "docking, realistic sensor and motors | the expert: docking / strict | the paper | "
        "machine, date | source |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in PAPER:
        folder = root / RELEASE / name
        metrics = json.loads((folder / "metrics.json").read_text())
        robust = json.loads((folder / "robustness.json").read_text())
        learned, expert, made = metrics["learned"], metrics["expert"], metrics["provenance"]
        realistic = robust["cells"]["realistic"]["learned"]["success_docking"]
        lines.append(
            f"| [`{name}`](models/{name}) | {_pct(learned['success_docking'])} | "
            f"{_pct(learned['success_strict'])} | {_pct(learned['station_contact_fraction'])} | "
            f"{_pct(realistic)} | {_pct(expert['success_docking'])} / "
            f"{_pct(expert['success_strict'])} | {PAPER[name]} | "
            f"{made['cpu'].split(' (')[0]}, {made['date']} | "
            f"[metrics]({RELEASE}/{name}/metrics.json), "
            f"[robustness]({RELEASE}/{name}/robustness.json) |"
        )
    return "\n".join(lines)


def timings_table(root: Path = ROOT) -> str:
    rows = json.loads((root / RELEASE / "timings.json").read_text())
    lines = ["| what | wall time | machine, date | source |", "|---|---|---|---|"]
    for row in rows["rows"]:
        lines.append(
            f"| {row['what']} | {row['seconds']:.0f} s | {rows['cpu']}, {rows['date']} | "
            f"[timings]({RELEASE}/timings.json) |"
        )
    return "\n".join(lines)


def benchmarks_table(root: Path = ROOT) -> str:
    """Where the speed targets stand, from the benchmarks' JSON under docs/benchmarks/."""
    bench = root / "docs" / "benchmarks"
    physics = json.loads((bench / "physics.json").read_text())
    generate = json.loads((bench / "generate.json").read_text())
    experts = json.loads((bench / "expert_rates.json").read_text())
    ratios = experts["replanning_over_smooth"]
    rows = [
        ("dm_env one-run API ≥ 0.2 of bare control steps/s",
         f"{physics['dm_env_ratio_to_bare']:.2f} (rounds {min(physics['dm_env_ratios']):.2f}–"
         f"{max(physics['dm_env_ratios']):.2f}); {physics['dm_env_with_expert_ratio_to_bare']:.2f} "
         "asking the expert's label every step (Gymnasium's single env)",
         "met; not met with the label every step", "physics.json", physics["provenance"]),
        ("default-expert generation ≥ 0.8 of bare physics",
         f"{generate['ratio_to_bare_physics']:.2f} (rounds {min(generate['ratios']):.2f}–"
         f"{max(generate['ratios']):.2f}); 2000 runs in {generate['wall_seconds']:.0f} s",
         "not met", "generate.json", generate["provenance"]),
        ("'replanning' ≥ 0.8 of 'smooth' on ring-goal starts",
         f"{experts['median_ratio']:.2f} (rounds {min(ratios):.2f}–{max(ratios):.2f})",
         "not met", "expert_rates.json", experts),
    ]  # fmt: skip
    lines = ["| target | measured | status | machine, date | source |", "|---|---|---|---|---|"]
    for target, figure, status, source, made in rows:
        lines.append(
            f"| {target} | {figure} | {status} | {made['cpu'].split(' (')[0]}, {made['date']} | "
            f"[{source}](benchmarks/{source}) |"
        )
    return "\n".join(lines)


def main() -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    print(results_table(), "", timings_table(), "", benchmarks_table(), sep="\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
