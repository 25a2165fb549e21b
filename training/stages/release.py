"""`marxbot-mj release`: a trained controller as a small folder others can use — its best
weights alone (no optimiser state, no last-epoch copy: ~1 MB) and a model card with the data,
the recipe, the DAgger rounds and the closed-loop metrics it was measured with, and the
commands that reproduce them. `marxbot-mj evaluate --model DIR` loads the folder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from marxbot_mj.data.output import OutputKind, claim, plan, write_json_atomic
from marxbot_mj.world.constants import NEAR_GOAL_WEIGHT_RADIUS
from training.fit.control_fit import fitted_labels
from training.net.checkpoint import FILE_NAME, load_checkpoint, save_checkpoint
from training.net.config import ModelConfig
from training.stages.evaluate import headline

KEEP_INFO = ("model", "train", "dataset", "normalisation", "target_scale", "best_epoch",
             "best_val_loss", "stopped", "parameters", "versions", "init_from",
             "control_fit")  # fmt: skip


RELEASE_FILES = (FILE_NAME, "README.md", "metrics.json")


def _is_earlier_release(out: Path) -> bool:
    """A released controller's folder written before folders carried a manifest."""
    names = {p.name for p in out.iterdir()}
    return FILE_NAME in names and names <= set(RELEASE_FILES)


RELEASE = OutputKind("released controller", "release", RELEASE_FILES, legacy=_is_earlier_release)


def release(
    run: str | Path,
    metrics: str | Path,
    out: str | Path,
    *,
    name: str,
    reproduce: list[str],
    notes: list[str] | None = None,
    seed_metrics: list[Path] | None = None,
    overwrite: bool = False,
    datasets: list[dict] | None = None,
) -> Path:
    """Write `out/checkpoint.safetensors` (the best weights of `run`) and `out/README.md`, the
    model card with the closed-loop `metrics` (an evaluation's metrics.json) and, given the
    evaluations of the same recipe's other training seeds (`seed_metrics`), the mean and spread
    over all of them; returns `out`. `datasets`: the records of the datasets a run trained on
    together (`train --data A,B`: not DAgger rounds). An earlier release there is replaced
    only with `overwrite` (`data.output`); everything is read and checked before the first
    byte is written."""
    out = Path(out)
    plan(out, RELEASE, overwrite=overwrite)
    checkpoint = load_checkpoint(run)
    found = json.loads(Path(metrics).read_text())
    others = [json.loads(Path(p).read_text()) for p in seed_metrics or []]
    seeds = _seed_table([found, *others]) if others else ""  # checked before anything is written
    history = checkpoint.info.get("history", [])
    info = kept_info(checkpoint.info)
    info["history"] = [{k: h[k] for k in ("epoch", "val_loss") if k in h} for h in history]
    card = _card(name, out, checkpoint.info, found, reproduce, notes or [], datasets=datasets)
    if seeds:
        card = card.replace("\n\n## Data and training", f"\n\n{seeds}\n## Data and training", 1)
    with claim(out, RELEASE, overwrite=overwrite) as output:
        save_checkpoint(out / FILE_NAME, info, checkpoint.model)
        write_json_atomic(out / "metrics.json", found)
        (out / "README.md").write_text(card)
        output.finish()
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def closed_loop_section(metrics: dict, name: str, seed_role: str) -> str:
    """A card's closed-loop table from an evaluation's metrics.json, its seed's role named."""
    learned, expert = metrics["learned"], metrics["expert"]
    position = learned["final_position_error_m"]
    heading = learned["final_heading_error_rad"]
    rows = [
        ("docking (2 cm, 5°)", _pct(learned["success_docking"])),
        ("strict (1 mm, 0.5°)", _pct(learned["success_strict"])),
        ("final position error, median / p90", f"{position['median'] * 1000:.1f} mm / "
         f"{position['p90'] * 1000:.1f} mm"),  # fmt: skip
        ("final heading error, median", f"{math.degrees(heading['median']):.2f}°"),
        ("touched the station", _pct(learned["station_contact_fraction"])),
        ("the expert from the same starts: docking / strict",
         f"{_pct(expert['success_docking'])} / {_pct(expert['success_strict'])}"),
    ]  # fmt: skip
    return "\n".join([
        "## Closed loop",
        "",
        f"{learned['runs']} runs from starts drawn with seed {metrics['config']['seed']} "
        f"({seed_role}):",
        "",
        "| metric | value |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in rows],
        "",
        headline(metrics, name) + ".",
        "",
    ])  # fmt: skip


def robustness_section(record: dict) -> str:
    """A card's robustness table from `marxbot-mj robustness`'s robustness.json."""
    lines = [
        "## Robustness",
        "",
        f"`marxbot-mj robustness`, {record['runs']} runs per cell from the starts of seed "
        f"{record['seed']} (docs/ROBUSTNESS.md; docs/results/SEEDS.md):",
        "",
        "| perturbation | docking | strict | touched the station | expert docking |",
        "|---|---|---|---|---|",
    ]
    for cell, values in record["cells"].items():
        learned, expert = values["learned"], values["expert"]
        lines.append(
            f"| {cell} | {_pct(learned['success_docking'])} | {_pct(learned['success_strict'])} "
            f"| {_pct(learned['station_contact_fraction'])} | "
            f"{_pct(expert['success_docking'])} |"
        )
    return "\n".join([*lines, ""])


def _card(
    name: str,
    folder: Path,
    info: dict,
    metrics: dict,
    reproduce: list[str],
    notes: list[str],
    seed_role: str = "its role: docs/results/SEEDS.md",
    datasets: list[dict] | None = None,
) -> str:
    model = ModelConfig.from_dict(info["model"])
    train, data, episode = info["train"], info["dataset"], info["dataset"].get("episode", {})
    together = datasets is not None and len(datasets) > 1  # `train --data A,B`, not DAgger
    dagger = "none" if together or (
        not info.get("init_from") and len(data.get("paths", [])) <= 1
    ) else (
        f"{len(data['paths']) - 1} round{'s' * (len(data['paths']) > 2)} (data aggregated from "
        f"{len(data['paths'])} datasets)"
    )  # fmt: skip
    made = [f"{_runs({'config': d})} of the episode {json.dumps(episode_of(d))}"
            for d in datasets] if together else [f"{_runs(data)} of the episode "
                                                 f"{json.dumps(episode)}"]  # fmt: skip
    lines = [
        f"# {name}",
        "",
        f"A {model.name} network ({info.get('parameters', 0):,} parameters) that drives the "
        f"marXbot from its laser scan alone ({'and the goal, ' if model.goal_conditioned else ''}"
        f"{data.get('task')}, {data.get('station')} station), trained by imitation of the "
        f"'{episode.get('expert', '?')}' expert.",
        "",
        "```bash",
        f"marxbot-mj evaluate --model {folder.as_posix()} --runs 500 --seed 5 "
        f"--out logs/eval/{name}-5",
        "```",
        "",
        closed_loop_section(metrics, name, seed_role),
        "## Data and training",
        "",
        f"* Data: {'; and '.join(made)}" + (" (trained on together)." if together else "."),
        f"* DAgger: {dagger}.",
        f"* Recipe: {train['recipe']} (batch {train['batch_size']}, Adam {train['lr']}, "
        f"{train['schedule']} over {train['max_epochs']} epochs, targets {train['target']} "
        f"standardised as {train['normalise']}, loss {train['loss']}, seed {train['seed']}); "
        f"best epoch {info.get('best_epoch')} of {len(info.get('history', []))}.",
        *_turns(model, train),
        *_colour_and_weight(model, train),
        *_control_fit(info),
        *[f"* {note}" for note in notes],
        "",
        "## Reproduce",
        "",
        "```bash",
        *reproduce,
        "```",
        "",
    ]
    return "\n".join(lines)


def _seed_table(seeds: list[dict]) -> str:
    """The headline metrics as mean (min – max) over the training seeds' evaluations (their
    metrics.json, read)."""
    stats = summary(seeds)
    starts = {(m["config"]["seed"], m["learned"]["runs"]) for m in seeds}
    if len(starts) > 1:
        raise ValueError(f"the seeds' evaluations used different starts {sorted(starts)}: "
                         "evaluate every seed with the same --runs and --seed")  # fmt: skip

    def fmt(key: str, scale: float, unit: str, digits: int) -> str:
        s = stats[key]
        return f"{s['mean'] * scale:.{digits}f} ({s['min'] * scale:.{digits}f} – " \
               f"{s['max'] * scale:.{digits}f}){unit}"  # fmt: skip

    rows = [
        ("docking (2 cm, 5°)", fmt("success_docking", 100, " %", 1)),
        ("strict (1 mm, 0.5°)", fmt("success_strict", 100, " %", 1)),
        ("final position error, median", fmt("final_position_error_median_m", 1000, " mm", 1)),
        ("final position error, p90", fmt("final_position_error_p90_m", 1000, " mm", 1)),
        ("final heading error, median",
         fmt("final_heading_error_median_rad", 180 / math.pi, "°", 2)),
        ("touched the station", fmt("station_contact_fraction", 100, " %", 2)),
    ]  # fmt: skip
    return "\n".join([
        f"Over {len(seeds)} training seeds of the same recipe (this one and "
        f"{len(seeds) - 1} others), the same starts: mean (min – max).",
        "",
        "| metric | over the seeds |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in rows],
        "",
    ])  # fmt: skip


def kept_info(info: dict) -> dict:
    """What a release keeps of a checkpoint's info: no optimiser state, no run history."""
    return {k: info[k] for k in KEEP_INFO if k in info}


def save_best_weights(run: str | Path, out: Path) -> Path:
    """The run's best weights alone at `out` (~1 MB), with the info a release keeps: what the
    research records under models/ commit behind their figures."""
    checkpoint = load_checkpoint(run)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, kept_info(checkpoint.info), checkpoint.model)
    return out


def episode_of(config: dict) -> dict:
    """A dataset record's episode (what `train` records as the run's episode)."""
    from marxbot_mj.episode.rules import EpisodeConfig

    return {k: config[k] for k in EpisodeConfig.__dataclass_fields__ if k in config}


def _runs(data: dict) -> str:
    made = data.get("config", {})
    return f"{made.get('runs', '?')} expert runs (seed {made.get('seed', '?')})"


def summary(evaluations: list[dict]) -> dict[str, Any]:
    """Mean and spread (min, max) of the headline metrics over several evaluations (each a
    metrics.json, read)."""
    rows = [m["learned"] for m in evaluations]
    out = {}
    for key, get in (
        ("success_docking", lambda m: m["success_docking"]),
        ("success_strict", lambda m: m["success_strict"]),
        ("final_position_error_median_m", lambda m: m["final_position_error_m"]["median"]),
        ("final_position_error_p90_m", lambda m: m["final_position_error_m"]["p90"]),
        ("final_heading_error_median_rad", lambda m: m["final_heading_error_rad"]["median"]),
        ("station_contact_fraction", lambda m: m["station_contact_fraction"]),
    ):
        values = [get(m) for m in rows]
        out[key] = {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}
    return out


def _turns(model: ModelConfig, train: dict) -> list[str]:
    """The card's line on a pose network's turned scans, in training and when driving."""
    parts = []
    if train.get("turn_scans"):
        parts.append("trained on every scan turned by a random number of rays (`--turn-scans`)")
    if model.estimates_pose and model.estimate_turns > 1:
        parts.append(
            f"drives on its station estimate averaged over {model.estimate_turns} copies of "
            "the scan turned evenly round (`--estimate-turns`)"
        )
    return [f"* Turned scans: {'; '.join(parts)}."] if parts else []


def _colour_and_weight(model: ModelConfig, train: dict) -> list[str]:
    """The card's lines on colour seen only far off, and on the near-goal weighting."""
    lines = []
    if model.colour_from:
        lines.append(
            f"* Colour: seen only for hits at least {model.colour_from:g} m away, fading in over "
            f"the next {model.colour_fade:g} m (`--colour-from`); nearer, the range alone."
        )
    if train.get("near_goal_weight", 1) != 1:
        lines.append(
            f"* Near-goal weight: the command's MSE counts {train['near_goal_weight']:g}x within "
            f"{NEAR_GOAL_WEIGHT_RADIUS * 100:g} cm of the goal (`--near-goal-weight`)."
        )
    return lines


def _control_fit(info: dict) -> list[str]:
    """The card's line on a pose network's control head refitted on the true poses."""
    fit = info.get("control_fit")
    if not fit:
        return []
    labels = fitted_labels(fit.get("expert", "recorded"))
    return [
        f"* Control head: re-initialised and fitted {fit['epochs']} epochs on the true poses "
        f"after training, to {labels} (`--control-epochs`, `--control-expert`; "
        f"{fit['seconds']:.0f} s)."
    ]
