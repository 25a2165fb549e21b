"""The README's results and timings tables and docs/BENCHMARKS.md's speed targets (a table and
its summary), made from the committed JSON they quote: run it without arguments, it prints them
in that order, and paste each where it stands.

`tests/test_published.py` and `tests/test_benchmarks_doc.py` make them again and fail where
the page says otherwise, so a number there cannot drift from its source.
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


NOT_LENT = "not measured: no GPU was lent to this work"


def _met(value: float, bar: float, most: bool = False) -> str:
    """'met' where value reaches the bar (at least it, or with `most` at most it)."""
    return "met" if (value <= bar if most else value >= bar) else "not met"


def _benchmark_rows(root: Path = ROOT) -> list[tuple[str, str, str, dict | None, list[str]]]:
    """Each speed target: (target, what was measured, status, the source's provenance or None,
    its sources relative to docs/). The statuses are worked out from the figures."""
    docs = root / "docs"

    def load(name: str) -> dict:
        return json.loads((docs / name).read_text())

    physics, generate = load("benchmarks/physics.json"), load("benchmarks/generate.json")
    experts, warp = load("benchmarks/expert_rates.json"), load("benchmarks/generate_warp_cpu.json")
    train, vector = load("training/bench_train.json"), load("gym/vector.json")
    timed = f"{RELEASE.removeprefix('docs/')}/timings.json"
    timings = load(timed)
    evaluation = {row["what"].split(":")[0]: row for row in timings["rows"]}
    task1 = evaluation["evaluate models/task1-poly"]
    task2 = evaluation["evaluate models/task2-poly"]
    ratios = experts["replanning_over_smooth"]
    dm_env, labelled = physics["dm_env_ratio_to_bare"], physics["dm_env_with_expert_ratio_to_bare"]
    ratio, baseline = generate["ratio_to_bare_physics"], train["baseline"]["flops_ratio"]
    on_cpu = warp["simulation"]["device"] == "cpu"  # the only Warp figure: no GPU was lent
    return [
        ("dm_env one-run API ≥ 0.2 of bare control steps/s",
         f"{dm_env:.2f} (rounds {min(physics['dm_env_ratios']):.2f}–"
         f"{max(physics['dm_env_ratios']):.2f})",
         _met(dm_env, 0.2), physics["provenance"], ["benchmarks/physics.json"]),
        ("dm_env with the expert's label asked every step (Gymnasium's single env) ≥ 0.2",
         f"{labelled:.2f}",
         _met(labelled, 0.2), physics["provenance"], ["benchmarks/physics.json"]),
        ("default-expert generation ≥ 0.8 of bare physics (issue 3 asked ≥ 0.7)",
         f"{ratio:.2f} (rounds {min(generate['ratios']):.2f}–{max(generate['ratios']):.2f})",
         _met(ratio, 0.8) + ("" if ratio >= 0.8 else f" (≥ 0.7: {_met(ratio, 0.7)})"),
         generate["provenance"], ["benchmarks/generate.json"]),
        ("the 2000-run Task 1 dataset in under 60 s (issue 3)",
         f"{generate['wall_seconds']:.0f} s, the whole command "
         f"({generate['setup_seconds']:.1f} s of it setup)",
         _met(generate["wall_seconds"], 60, most=True) if generate["runs"] == 2000 else "–",
         generate["provenance"], ["benchmarks/generate.json"]),
        ("'replanning' ≥ 0.8 of 'smooth' on ring-goal starts",
         f"{experts['median_ratio']:.2f} (rounds {min(ratios):.2f}–{max(ratios):.2f})",
         _met(experts["median_ratio"], 0.8), experts, ["benchmarks/expert_rates.json"]),
        ("`bench train`: the baseline ≥ 0.35 of the matmul rate",
         f"{baseline:.2f} (max pooling + dropout {train['maxpool+dropout']['flops_ratio']:.2f}), "
         f"under load: load average {train['load_average_1min_at_end']:.1f} at its end",
         _met(baseline, 0.35) + " in this run", train["provenance"],
         ["training/bench_train.json"]),
        ("the Gymnasium vector env ≥ 0.8 of the runner's `run()`",
         f"{vector['ratio_to_runner']:.2f} (rounds {min(vector['ratios']):.2f}–"
         f"{max(vector['ratios']):.2f})",
         _met(vector["ratio_to_runner"], 0.8), vector["provenance"], ["gym/vector.json"]),
        ("Warp on one GPU: ≥ 300 000 control steps/s with scans and the expert",
         f"no GPU figure; Warp's CPU device: {warp['control_steps_per_s']:.0f} control steps/s "
         f"({warp['runs']} runs), {warp['ratio_to_bare_physics']:.2f} of its own bare stepping, "
         f"{warp['ratio_to_mujoco_backend']:.2f} of the MuJoCo backend in the same run",
         NOT_LENT if on_cpu else "see docs/WARP.md", warp["provenance"],
         ["benchmarks/generate_warp_cpu.json"]),
        ("Warp on one GPU: a 2000-run dataset in ≤ 2 s",
         f"no GPU figure; the MuJoCo backend on the CPU: {generate['wall_seconds']:.0f} s",
         NOT_LENT, generate["provenance"], ["benchmarks/generate.json"]),
        ("Warp on one GPU: a 2000-run closed-loop evaluation in ≤ 3 s",
         f"no GPU figure; the MuJoCo backend on the CPU: {task1['seconds']:.0f} s for "
         "`models/task1-poly`, learner and expert",
         NOT_LENT, timings, [timed]),
        ("`experiment task2-poly-dagger` from scratch in ≤ 60 min on 2 cores",
         "not run with today's code; its last stage alone, a 2000-run Task 2 evaluation of "
         f"learner and expert (`models/task2-poly`), took {task2['seconds']:.0f} s",
         "not measured", timings, [timed]),
        ("`bench train-to-quality`: each of the paper's networks to its R² in ≤ 5 min",
         "no committed figure: the earlier runs' JSON was not kept (their text: "
         "`git show c8cde9d:docs/BENCHMARKS.md`)",
         "not re-measured", None, []),
    ]  # fmt: skip


def benchmarks_table(root: Path = ROOT) -> str:
    """Where the speed targets stand, from the benchmarks' JSON under docs/."""
    lines = ["| target | measured | status | machine, date | source |", "|---|---|---|---|---|"]
    for target, figure, status, made, sources in _benchmark_rows(root):
        machine = f"{made['cpu'].split(' (')[0]}, {made['date']}" if made else "–"
        links = ", ".join(f"[{Path(s).name}]({s})" for s in sources) or "–"
        lines.append(f"| {target} | {figure} | **{status}** | {machine} | {links} |")
    return "\n".join(lines)


def benchmarks_summary(root: Path = ROOT) -> str:
    """The targets by status, a line each, from the same rows as the table."""
    groups: dict[str, list[str]] = {"met": [], "not met": [], "not measured": [],
                                    "not re-measured": []}  # fmt: skip
    for target, _, status, _, _ in _benchmark_rows(root):
        groups[next(k for k in reversed(groups) if status.startswith(k))].append(target)
    return "\n".join(
        f"* **{key.capitalize()}** ({len(targets)}): " + "; ".join(targets) + "."
        for key, targets in groups.items()
        if targets
    )


def main() -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    print(
        results_table(),
        "",
        timings_table(),
        "",
        benchmarks_table(),
        "",
        benchmarks_summary(),
        sep="\n",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
