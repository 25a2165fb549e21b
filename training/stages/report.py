"""The experiment's `report.md`: our offline and closed-loop numbers beside the paper's."""

from __future__ import annotations

import json
import os
import platform
import re
import statistics
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from marxbot_mj.bench import cpu_name
from training.stages.presets import PAPER_R2, Preset

_PAPER_CLOSED_LOOP = (
    "The paper reports no closed-loop success rate. Read off its distances-from-goal figures, the "
    "learned monochrome controller ends about 4 cm / 0.12 rad from the goal (median) and the "
    "polychrome one about 1.5 cm / 0.05 rad; its text says the monochrome controller ends "
    '"ultimately reaching the goal pose".'
)


_OFFLINE_COLUMNS = [
    "network",
    "station",
    "loss",
    "R² linear (ours)",
    "R² angular (ours)",
    "orig. R² linear",
    "orig. R² angular",
    "paper orig. R² linear",
    "paper orig. R² angular",
    "best epoch",
]
_CLOSED_LOOP_COLUMNS = [
    "controller",
    "strict success (1 mm, 0.5°)",
    "docking success (2 cm, 5°)",
    "final position error median [IQR] (cm)",
    "final heading error median (rad)",
    "p90 position (cm)",
    "touched station",
    "path length vs expert",
    "R² linear / angular vs expert along own trajectory",
]


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _f(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or value != value else f"{value:.{digits}f}"


def _who(result: dict, who: str) -> str:
    """A closed-loop row's name: the learned network's, or the expert's on its station."""
    training = result["training"]
    return training.name if who == "learned" else f"expert ({training.episode.station})"


def _offline_rows(preset: Preset, results: list[dict]) -> list[str]:
    rows = [
        _row(_OFFLINE_COLUMNS),
        _row(["---"] * len(_OFFLINE_COLUMNS)),
    ]
    for r in results:
        t = r["training"]
        metrics = json.loads((r["checkpoint"].parent / "metrics.json").read_text())
        val = metrics["splits"]["validation"]
        lin, ang = val["linear_velocity"], val["angular_velocity"]
        paper = PAPER_R2.get(t.paper_key or "", (None, None))
        rows.append(
            f"| {t.name} | {t.episode.station} | {preset.train_config(t).loss} | "
            f"{_f(lin['r2'])} | {_f(ang['r2'])} | "
            f"{_f(lin['r2_original'])} | {_f(ang['r2_original'])} | "
            f"{_f(paper[0])} | {_f(paper[1])} | "
            f"{metrics['best_epoch']} of {metrics['epochs']} |"
        )
    return rows


def _closed_loop_rows(results: list[dict]) -> list[str]:
    rows = [
        _row(_CLOSED_LOOP_COLUMNS),
        _row(["---"] * len(_CLOSED_LOOP_COLUMNS)),
    ]
    for r in results:
        for who in ("learned", "expert"):
            m = r["closed_loop"][who]
            pos, head = m["final_position_error_m"], m["final_heading_error_rad"]
            scores = m["command_vs_expert_along_own_trajectory"]
            ratio = m.get("path_length_vs_reference", {}).get("median")
            name = _who(r, who)
            rows.append(
                f"| {name} | {m['success_strict']:.1%} | {m['success_docking']:.1%} | "
                f"{pos['median'] * 100:.2f} [{pos['q25'] * 100:.2f}, {pos['q75'] * 100:.2f}] | "
                f"{_f(head['median'])} | {pos['p90'] * 100:.2f} | "
                f"{m['station_contact_fraction']:.1%} | "
                f"{_f(ratio, 2)} | {_f(scores['r2_linear'])} / {_f(scores['r2_angular'])} |"
            )
    return rows


def _seed_groups(results: list[dict]) -> dict[str, list[dict]]:
    """Trainings that differ only in their seed (names ending -seedN), by the name before it."""
    groups: dict[str, list[dict]] = {}
    for r in results:
        match = re.fullmatch(r"(.+)-seed\d+", r["training"].name)
        if match:
            groups.setdefault(match.group(1), []).append(r)
    return {k: v for k, v in groups.items() if len(v) > 1}


def _spread(values: list[float], scale: float, digits: int, unit: str = "") -> str:
    """mean ± sample standard deviation [min, max] of `values` * `scale`."""
    v = [x * scale for x in values]
    sd = statistics.stdev(v)
    return (
        f"{statistics.fmean(v):.{digits}f} ± {sd:.{digits}f}{unit} "
        f"[{min(v):.{digits}f}, {max(v):.{digits}f}]"
    )


_SEED_COLUMNS = [
    "controller",
    "seeds",
    "docking success (2 cm, 5°) %",
    "strict success (1 mm, 0.5°) %",
    "median final position error (mm)",
    "median final heading error (°)",
    "p90 position (cm)",
    "touched station %",
]


def _seed_rows(preset: Preset, groups: dict[str, list[dict]]) -> list[str]:
    """Mean ± standard deviation [min, max] over the training seeds of each group."""
    rows = [_row(_SEED_COLUMNS), _row(["---"] * len(_SEED_COLUMNS))]
    for name, members in groups.items():
        learned = [r["closed_loop"]["learned"] for r in members]
        seeds = ", ".join(str(preset.train_config(r["training"]).seed) for r in members)
        cells = [
            _spread([m["success_docking"] for m in learned], 100, 1),
            _spread([m["success_strict"] for m in learned], 100, 1),
            _spread([m["final_position_error_m"]["median"] for m in learned], 1000, 2),
            _spread([m["final_heading_error_rad"]["median"] for m in learned], 57.29578, 2),
            _spread([m["final_position_error_m"]["p90"] for m in learned], 100, 2),
            _spread([m["station_contact_fraction"] for m in learned], 100, 1),
        ]
        rows.append(_row([name, seeds, *cells]))
    return rows


def _tolerance_rows(results: list[dict]) -> list[str]:
    """Each controller's success at the tolerances between strict and docking."""
    from marxbot_mj.metrics.closed_loop import TOLERANCES, tolerance_name

    names = [tolerance_name(p, h) for p, h in TOLERANCES]
    rows = [_row(["controller", *names]), _row(["---"] * (len(names) + 1))]
    for r in results:
        for who in ("learned", "expert"):
            found = r["closed_loop"][who].get("success_by_tolerance")
            if found:  # metrics written before it was measured have none
                name = _who(r, who)
                rows.append(_row([name, *(f"{found[n]:.1%}" for n in names)]))
    return rows if len(rows) > 2 else []


_DAGGER_COLUMNS = ["training", "round", "β", "samples (all rounds)", "docking", "strict",
                   "median final error", "station contact"]  # fmt: skip


def _dagger_rows(results: list[dict], out: Path) -> list[str]:
    """Each DAgger training's rounds, as its OUT/NAME/dagger/dagger.json records them."""
    rows = []
    for r in results:
        path = out / r["training"].name / "dagger" / "dagger.json"
        if not r["training"].dagger_rounds or not path.exists():
            continue
        state = json.loads(path.read_text())
        config = state["config"]
        if not rows:
            rows = [
                f"Each round's network on its own check: {config['eval_runs']} starts of seed "
                f"{config['eval_seed']}, apart from the closed loop above; "
                f"{config['runs_per_round']} mixture runs a round, every state labelled by the "
                "expert, all rounds aggregated.",
                "",
                _row(_DAGGER_COLUMNS),
                _row(["---"] * len(_DAGGER_COLUMNS)),
            ]
        for k in state["rounds"]:
            rows.append(
                _row(
                    [
                        r["training"].name,
                        str(k["round"]),
                        f"{k['beta']:g}",
                        f"{k['samples_aggregated']:,}",
                        f"{k['success_docking']:.1%}",
                        f"{k['success_strict']:.1%}",
                        f"{k['final_position_error_m'] * 100:.2f} cm",
                        f"{k['station_contact_fraction']:.1%}",
                    ]
                )
            )
    return rows


def _figures(results: list[dict], out: Path) -> list[str]:
    lines = []
    later_seeds = {id(r) for group in _seed_groups(results).values() for r in group[1:]}
    for r in results:
        name = r["training"].name
        if id(r) in later_seeds:  # one seed's figures stand for the group's; the rest stay in OUT
            train = os.path.relpath(r["checkpoint"].parent / "figures", out)
            lines.append(f"\n### {name}\n\nFigures: `{train}/`, `{name}/eval/figures/`.")
            continue
        lines.append(f"\n### {name}\n")
        train_figures = sorted((r["checkpoint"].parent / "figures").glob("*.png"))
        train_figures += sorted((out / name / "dagger" / "figures").glob("*.png"))
        eval_figures = sorted((out / name / "eval" / "figures").glob("**/*.png"))
        for path in train_figures + eval_figures:
            rel = os.path.relpath(path, out)
            lines.append(f"![{name}: {path.stem}]({rel})")
        recordings = sorted((out / name / "eval" / "recordings").glob("*.rrd"))
        if recordings:
            names = ", ".join(f"`{os.path.relpath(p, out)}`" for p in recordings)
            lines.append(f"\nRerun recordings: {names} (`marxbot-mj view FILE`).")
    return lines


def _epochs(preset: Preset) -> str:
    from training.fit.config import RECIPES

    recipe = RECIPES[preset.recipe]
    epochs = preset.max_epochs or recipe["max_epochs"]
    patience = preset.patience or recipe["patience"]
    if patience >= epochs:
        return f"{epochs} epochs"
    return f"at most {epochs} epochs, early stopping after {patience}"


def write_report(
    preset: Preset, out: Path, results: list[dict], timings: dict[str, float], command: str
) -> Path:
    versions = {
        n: metadata.version(n) for n in ("marxbot-mj", "mujoco", "dm-control", "torch", "numpy")
    }
    rounds = _dagger_rows(results, out)
    lines = [
        f"# Experiment `{preset.name}`",
        "",
        preset.description + ".",
        "",
        f"Command: `{command}`; written {datetime.now(UTC):%Y-%m-%d %H:%M} UTC on "
        f"{cpu_name()} with {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}; "
        + ", ".join(f"{k} {v}" for k, v in versions.items())
        + ".",
        "",
        f"Settings: {preset.data_runs} expert runs per dataset (70/15/15 % by run), the "
        f"{preset.recipe} training recipe ({_epochs(preset)}), {preset.eval_runs} closed-loop "
        f"runs from unseen starts (seed {preset.eval_seed}, used for nothing else; data seed 0).",
        *[f"\n**Differs from the paper:** {note}" for note in preset.notes],
        *(
            [
                f"\n**Partial:** {len(results)} of {len(preset.trainings)} trainings are done; "
                f"run the same command again to continue."
            ]
            if len(results) < len(preset.trainings)
            else []
        ),
        "",
        "## Offline: validation set",
        "",
        "R² (ours) is the coefficient of determination 1 − SS_res/SS_tot; *orig. R²* is what the "
        "original project called R² (the squared correlation of prediction and target), the number "
        "the paper gives (its text gives the angular values, its regression figures' legends "
        "the linear ones and the polychrome row). Linear velocity (l + r)/2, angular "
        "(r − l)/0.15.",
        "",
        *_offline_rows(preset, results),
        "",
        "## Closed loop",
        "",
        "The network drives from the laser scan alone; the expert drives from the same starts. "
        "Success is judged on the pose the run ends in. " + _PAPER_CLOSED_LOOP,
        "",
        *_closed_loop_rows(results),
        "",
        *(
            ["### Success against the tolerance", "", *_tolerance_rows(results), ""]
            if _tolerance_rows(results)
            else []
        ),
        *(
            [
                "### Over training seeds",
                "",
                "Mean ± standard deviation [min, max] over trainings that differ only in their "
                "seed (weights, shuffling; the same dataset and closed-loop starts).",
                "",
                *_seed_rows(preset, _seed_groups(results)),
                "",
            ]
            if _seed_groups(results)
            else []
        ),
        *(["### DAgger rounds", "", *rounds, ""] if rounds else []),
        "## Wall times (s)",
        "",
        *(
            ["| stage | seconds |", "|---|---|"]
            + [f"| {stage} | {seconds} |" for stage, seconds in timings.items()]
            if timings
            else [
                "None: every training and evaluation was reused from finished runs in the output "
                "folder."
            ]
        ),
        "",
        "## Figures",
        *_figures(results, out),
        "",
        "## Configs",
        "",
        "```json",
        json.dumps(
            [
                {
                    "training": r["training"].name,
                    "episode": r["training"].episode.to_dict(),
                    "train": preset.train_config(r["training"]).to_dict(),
                    "dagger_rounds": r["training"].dagger_rounds,
                    "dataset": str(r["data"]),
                    "checkpoint": str(r["checkpoint"]),
                }
                for r in results
            ],
            indent=2,
        ),
        "```",
        "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def _compact_png(source: Path, target: Path) -> None:
    """Copy a figure as a 256-colour PNG: a third of the size for line plots and heat maps,
    which use few colours, so committed results stay small."""
    from PIL import Image

    with Image.open(source) as image:
        image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(
            target, optimize=True
        )


def publish(out: Path, dest: Path) -> list[Path]:
    """Copy `out/report.md` and every figure it embeds (as compact PNGs) to `dest`, keeping
    relative paths (for committing results without datasets, checkpoints or recordings)."""
    import re

    report = (out / "report.md").read_text()
    copied = [dest / "report.md"]
    dest.mkdir(parents=True, exist_ok=True)
    for rel in re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", report):
        target = dest / rel
        if not target.resolve().is_relative_to(dest.resolve()) or Path(rel).is_absolute():
            raise ValueError(f"{out / 'report.md'} embeds {rel!r}, outside the report's folder")
        target.parent.mkdir(parents=True, exist_ok=True)
        _compact_png(out / rel, target)
        copied.append(target)
    (dest / "report.md").write_text(report)
    return copied
