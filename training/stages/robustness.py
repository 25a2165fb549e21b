"""`marxbot-mj robustness --model M`: a controller and the expert driven from the same starts
under each perturbation of the matrix, one evaluation per cell (docs/ROBUSTNESS.md).

Output folder::

    OUT/CELL/                 the cell's evaluation (`evaluate`'s folder: runs, metrics.json)
    OUT/robustness.json       every cell's docking, strict and contact, learner and expert
    OUT/figures/NAME.png      docking and strict against the level, per perturbation
    OUT/report.md             the table and the figures

Cells are reused when run again (each is an evaluation); the matrix is drawn on one seed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marxbot_mj.data.output import OutputKind, claim, write_json_atomic
from marxbot_mj.data.provenance import provenance
from marxbot_mj.episode.perturbations import Perturbations
from training.stages.config import EvaluateConfig
from training.stages.evaluate import evaluate


@dataclass(frozen=True)
class Sweep:
    """One perturbation at several levels (`option`: a Perturbations field), or one setting."""

    name: str
    option: str
    levels: tuple[float | str, ...]  # numbers, or the names of choices (a palette)
    unit: str = ""
    scale: float = 1.0  # level shown as level * scale (cm for metres...)

    def cell(self, level: float | str) -> str:
        return f"{self.option}={level if isinstance(level, str) else format(level, 'g')}"


# The matrix: each perturbation at the levels the robustness issue measured, then the combined
# "realistic" setting (scan sigma 1 cm, 2 % dropout, colour +-20 %, wheel 5 %, 1-step lag).
SWEEPS = (
    Sweep("scan range noise", "scan_noise", (0.005, 0.01, 0.02, 0.05), "cm", 100),
    Sweep("rays returning nothing", "ray_dropout", (0.02, 0.05, 0.10), "%", 100),
    Sweep("hit colour x U(1-c, 1+c)", "colour_noise", (0.2,), "%", 100),
    Sweep("station brightness", "station_brightness", (0.8,), "x"),
    Sweep("wheel noise", "wheel_noise", (0.02, 0.05, 0.10), "%", 100),
    Sweep("command lag", "lag_steps", (1,), "steps"),
    # Station variants and distractors (ours: scale +-10 %, the palettes, 2 and 4 objects).
    Sweep("station scale", "station_scale", (0.9, 1.1), "x"),
    Sweep("station palette", "station_palette", ("darker", "lighter", "swapped"), "palette"),
    Sweep("distractor objects", "distractors", (2, 4), "objects"),
)
REALISTIC = Perturbations(
    scan_noise=0.01, ray_dropout=0.02, colour_noise=0.2, wheel_noise=0.05, lag_steps=1
)
ROBUSTNESS = OutputKind(
    "robustness matrix", "robustness", ("clean", "realistic", "*=*", "robustness.json",
                                        "figures", "report.md"),
    resumable=True,
)  # fmt: skip


def cells(only: tuple[str, ...] = ()) -> dict[str, Perturbations]:
    """Cell name -> its perturbations: 'clean', 'OPTION=LEVEL' for each sweep's level, and
    'realistic'; `only`: the options (or 'realistic') to keep beside 'clean'."""
    out = {"clean": Perturbations()}
    for sweep in SWEEPS:
        if only and sweep.option not in only:
            continue
        for level in sweep.levels:
            out[sweep.cell(level)] = Perturbations(**{sweep.option: level})
    if not only or "realistic" in only:
        out["realistic"] = REALISTIC
    return out


def _row(metrics: dict[str, Any], who: str) -> dict[str, float]:
    m = metrics[who]
    return {
        "success_docking": m["success_docking"],
        "success_strict": m["success_strict"],
        "station_contact_fraction": m["station_contact_fraction"],
    }


def run_robustness(
    model: str | Path,
    out: str | Path,
    *,
    runs: int = 100,
    seed: int = 4242,
    only: tuple[str, ...] = (),
    threads: int = 0,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Every cell's evaluation into `out`, then robustness.json, the figures and report.md."""
    out = Path(out)
    known = {s.option for s in SWEEPS} | {"realistic"}
    unknown = sorted(set(only) - known)
    if unknown:
        raise ValueError(
            f"unknown perturbation {', '.join(unknown)} for --only: choose from "
            f"{', '.join(sorted(known))}"
        )
    config = EvaluateConfig(runs=runs, seed=seed, demos=False, figures=False)
    with claim(out, ROBUSTNESS) as output:
        results = {}
        for name, world in cells(only).items():
            log(f"== {name} ==")
            metrics = evaluate(model, out / name, config, threads=threads, perturbations=world)
            results[name] = {
                "perturbations": world.perturbed(),
                "learned": _row(metrics, "learned"),
                "expert": _row(metrics, "expert"),
            }
        record = {"model": str(model), "runs": runs, "seed": seed, "provenance": provenance(),
                  "cells": results}  # fmt: skip
        write_json_atomic(out / "robustness.json", record)
        figures = [_figure(sweep, results, out / "figures") for sweep in SWEEPS
                   if any(k.startswith(f"{sweep.option}=") for k in results)]  # fmt: skip
        (out / "report.md").write_text(report(record, [f.relative_to(out) for f in figures]))
        output.finish()
    return record


def _figure(sweep: Sweep, results: dict, folder: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [getattr(Perturbations(), sweep.option), *sweep.levels]  # clean: its default
    names = ["clean", *(sweep.cell(level) for level in sweep.levels)]
    named = any(isinstance(level, str) for level in levels)  # choices: evenly spaced, labelled
    at = list(range(len(levels))) if named else [lv * sweep.scale for lv in levels]
    if not named:  # in order of the level (the clean one may lie between: scale 0.9 .. 1.1)
        at, names = (list(t) for t in zip(*sorted(zip(at, names, strict=True)), strict=True))
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    for who, style in (("learned", "-o"), ("expert", "--s")):
        for key, label in (("success_docking", "docking 2 cm / 5°"),
                           ("success_strict", "strict 1 mm / 0.5°")):  # fmt: skip
            values = [100 * results[n][who][key] for n in names if n in results]
            shown = [x for x, n in zip(at, names, strict=True) if n in results]
            ax.plot(shown, values, style, label=f"{who}: {label}")
    if named:
        ax.set_xticks(at, [str(level) for level in levels])
    ax.set_xlabel(f"{sweep.name} ({sweep.unit})")
    ax.set_ylabel("runs (%)")
    ax.set_ylim(-3, 103)
    ax.legend(fontsize=7)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{sweep.option}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(record: dict[str, Any], figures: list[Path]) -> str:
    """The matrix as a markdown table, learner beside expert, and the figures."""
    lines = [
        "# Robustness matrix",
        "",
        f"Model `{record['model']}`, {record['runs']} runs per cell from the starts of seed "
        f"{record['seed']}; the expert from the same starts. Docking: 2 cm / 5°; strict: "
        "1 mm / 0.5°.",
        "",
        "| cell | learned docking | learned strict | learned contact | expert docking | "
        "expert strict |",
        "|---|---|---|---|---|---|",
    ]
    for name, cell in record["cells"].items():
        learned, expert = cell["learned"], cell["expert"]
        lines.append(
            f"| {name} | {learned['success_docking']:.1%} | {learned['success_strict']:.1%} | "
            f"{learned['station_contact_fraction']:.1%} | {expert['success_docking']:.1%} | "
            f"{expert['success_strict']:.1%} |"
        )
    lines += ["", *(f"![{f.stem}]({f.as_posix()})" for f in figures), ""]
    return "\n".join(lines)


def load(path: str | Path) -> dict[str, Any]:
    return json.loads((Path(path) / "robustness.json").read_text())
