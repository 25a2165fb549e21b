"""Robust training recipes measured (the robustness issue, item 3): one JSON per recipe from its
training seeds' robustness matrices, the targets checked, and the table of
docs/results/robust/README.md.

    python tools/robust_recipes.py --runs logs/robust-report --out docs/results/robust
    python tools/robust_recipes.py --table docs/results/robust   # print the table

`--runs` holds, per recipe R and training seed S, `R-seedS/` (the `marxbot-mj train` run) and
`R-seedS-rob/robustness.json` (`marxbot-mj robustness` on the report seed). Seed 0's weights
are its release's (models/R, `marxbot-mj release` first); the other seeds' best weights go to
models/robust/ (pretrained controllers live under models/, each within 5 MiB).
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

WEIGHTS = ROOT / "models" / "robust"
RELEASED = ROOT / "docs" / "results" / "release-2026-12-25"  # the controllers before
KEYS = ("success_docking", "success_strict", "station_contact_fraction")
# The single perturbations at the middle levels the issue names, and the world's variants.
MIDDLE = ("scan_noise=0.01", "ray_dropout=0.05", "colour_noise=0.2", "wheel_noise=0.05",
          "lag_steps=1")  # fmt: skip
VARIANTS = ("station_scale=0.9", "station_scale=1.1", "station_palette=darker",
            "station_palette=lighter", "station_palette=swapped", "distractors=2",
            "distractors=4")  # fmt: skip
TABLE_CELLS = ("clean", "realistic", *MIDDLE, "station_brightness=0.8", *VARIANTS)


def _spread(values: list[float]) -> dict[str, float]:
    return {"mean": round(statistics.fmean(values), 4), "min": min(values), "max": max(values),
            "sd": round(statistics.stdev(values), 4) if len(values) > 1 else 0.0}  # fmt: skip


def _targets(station: str, mean: dict) -> list[dict]:
    """The issue's targets for Task 1 (mean over the training seeds): what each asks, the
    measured value and whether it is met. Every variant is held to the unseen variants' bar;
    which of them the training data held is said in docs/results/robust/README.md."""
    d = {cell: m["success_docking"] for cell, m in mean.items()}
    today = json.loads((RELEASED / f"task1-{station}" / "metrics.json").read_text())
    seed, was = today["config"]["seed"], today["learned"]
    out = [
        (f"clean docking no worse than today's task1-{station} ({100 * was['success_docking']:.1f}"
         f" % on seed {seed})", d["clean"], d["clean"] >= was["success_docking"]),
        (f"clean strict no worse than today's ({100 * was['success_strict']:.1f} %)",
         mean["clean"]["success_strict"], mean["clean"]["success_strict"] >= was["success_strict"]),
        ("realistic docking >= 97 %", d["realistic"], d["realistic"] >= 0.97),
        ("realistic strict >= 60 %", mean["realistic"]["success_strict"],
         mean["realistic"]["success_strict"] >= 0.60),
        ("realistic contact <= 1 %", mean["realistic"]["station_contact_fraction"],
         mean["realistic"]["station_contact_fraction"] <= 0.01),
    ]  # fmt: skip
    for cell in MIDDLE:
        out.append((f"{cell} docking within 2 points of clean", d[cell],
                    d[cell] >= d["clean"] - 0.02))  # fmt: skip
    for cell in VARIANTS:
        out.append(
            (
                f"{cell} docking >= 95 %, contact <= 1 %",
                d[cell],
                d[cell] >= 0.95 and mean[cell]["station_contact_fraction"] <= 0.01,
            )
        )
    return [{"target": t, "value": round(v, 4), "met": bool(m)} for t, v, m in out]


def _weights(run: Path, recipe: str, seed: int) -> Path:
    """Where the seed's best weights are kept: seed 0's in its release (models/RECIPE, by the
    rule in SEEDS.md), the others' alone (~1 MB, no optimiser state, as a release keeps them)
    in models/robust/."""
    from training.stages.release import save_best_weights

    released = ROOT / "models" / recipe / "checkpoint.safetensors"
    if seed == 0 and released.is_file():
        return released
    return save_best_weights(run, WEIGHTS / f"{recipe}-seed{seed}.safetensors")


def recipe_record(runs: Path, recipe: str, out: Path) -> dict:
    from marxbot_mj.data.provenance import provenance

    seeds, cells, expert, made = [], {}, {}, None
    folders = sorted(runs.glob(f"{recipe}-seed[0-9]"))
    for folder in folders:
        matrix = json.loads((folder.parent / f"{folder.name}-rob" / "robustness.json").read_text())
        made = made or matrix
        config = json.loads((folder / "config.json").read_text())
        weights = _weights(folder, recipe, config["train"]["seed"])
        seed_cells = {n: {k: c["learned"][k] for k in KEYS} for n, c in matrix["cells"].items()}
        for name, cell in matrix["cells"].items():
            cells.setdefault(name, []).append(seed_cells[name])
            expert[name] = {k: cell["expert"][k] for k in KEYS}
        seeds.append({
            "seed": config["train"]["seed"],
            "weights": weights.relative_to(ROOT).as_posix(),
            "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
            "robustness_provenance": matrix["provenance"],
            "cells": seed_cells,
        })  # fmt: skip
    mean = {n: {k: statistics.fmean(c[k] for c in v) for k in KEYS} for n, v in cells.items()}
    spread = {n: {k: _spread([c[k] for c in v]) for k in KEYS} for n, v in cells.items()}
    first = json.loads((folders[0] / "config.json").read_text())
    record = {
        "recipe": recipe,
        "task": first["dataset"]["task"],
        "station": first["dataset"]["station"],
        "model": first["model"],
        "augment": first["train"]["augment"],
        "data": [p.replace(str(ROOT) + "/", "") for p in first["dataset"]["paths"]],
        "report_seed": made["seed"],
        "runs_per_cell": made["runs"],
        "mean": mean,
        "spread": spread,
        "expert": expert,
        "targets": _targets(first["dataset"]["station"], mean),
        "seeds": seeds,
        "provenance": {**provenance(),
                       "command": " ".join(["python tools/robust_recipes.py", *sys.argv[1:]])},
    }  # fmt: skip
    (out / f"{recipe}.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


def _cell(record: dict, cell: str) -> str:
    m, s = record["mean"].get(cell), record["spread"].get(cell)
    if m is None:
        return "–"
    return (f"{100 * m['success_docking']:.1f} ± {100 * s['success_docking']['sd']:.1f} / "
            f"{100 * m['success_strict']:.1f}")  # fmt: skip


def _released(station: str) -> dict:
    """The released Task 1 controller's matrix at `station` (its own report seed), with the
    world's variant cells measured apart on the same seed (variants.json) where there are."""
    folder = RELEASED / f"task1-{station}"
    matrix = json.loads((folder / "robustness.json").read_text())
    if (folder / "variants.json").is_file():
        variants = json.loads((folder / "variants.json").read_text())
        if variants["seed"] != matrix["seed"] or variants["runs"] != matrix["runs"]:
            raise ValueError(f"{folder}: variants.json was measured on other starts")
        matrix["cells"] = {**variants["cells"], **matrix["cells"]}
    return matrix


def _before(matrix: dict, cell: str) -> str:
    learned = matrix["cells"].get(cell, {}).get("learned")
    if learned is None:
        return "–"
    return f"{100 * learned['success_docking']:.0f} / {100 * learned['success_strict']:.0f}"


def table(folder: Path) -> str:
    """Per cell, each recipe beside the released controller of its station: docking / strict
    (%) of the released one (its own report seed, 100 runs a cell), then the recipe's docking
    ± sd / strict (%, mean of the training seeds); last, how many targets each recipe meets."""
    records = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
    before = [_released(r["station"]) for r in records]
    head = "| cell | " + " | ".join(
        f"`task1-{r['station']}` (released, seed {m['seed']}) | `{r['recipe']}`"
        for r, m in zip(records, before, strict=True)
    ) + " |"  # fmt: skip
    rows = [head, "|---|" + "---|" * 2 * len(records)]
    for cell in TABLE_CELLS:
        shown = [f"{_before(m, cell)} | {_cell(r, cell)}"
                 for r, m in zip(records, before, strict=True)]  # fmt: skip
        rows.append(f"| {cell} | " + " | ".join(shown) + " |")
    met = [f"– | {sum(t['met'] for t in r['targets'])} of {len(r['targets'])}" for r in records]
    rows.append("| targets met | " + " | ".join(met) + " |")
    return "\n".join(rows)


def targets_table(folder: Path) -> str:
    """Each recipe's targets: what is asked, the mean measured, met or not."""
    rows = ["| recipe | target | measured (mean of seeds) | |", "|---|---|---|---|"]
    for path in sorted(folder.glob("*.json")):
        r = json.loads(path.read_text())
        rows += [f"| `{r['recipe']}` | {t['target']} | {100 * t['value']:.1f} % | "
                 f"{'met' if t['met'] else '**not met**'} |" for t in r["targets"]]  # fmt: skip
    return "\n".join(rows)


DEV_CELLS = ("clean", "realistic", "scan_noise=0.01", "ray_dropout=0.02", "ray_dropout=0.05",
             "colour_noise=0.2", "station_brightness=0.8", "lag_steps=1", "station_scale=1.1",
             "station_palette=lighter", "station_palette=swapped", "distractors=4")  # fmt: skip


def development(runs: Path, names: list[str], out: Path) -> dict:
    """The development runs (one training seed each, the development seed's matrix): what each
    recipe was and its cells, in the order tried."""
    from marxbot_mj.data.provenance import provenance
    from training.net.config import ModelConfig

    tried = []
    for name in names:
        config = json.loads((runs / name / "config.json").read_text())
        matrix = json.loads((runs / f"{name}-rob" / "robustness.json").read_text())
        tried.append({
            "name": name,
            "station": config["dataset"]["station"],
            "model": ModelConfig.from_dict(config["model"]).name,
            "augment": config["train"]["augment"],
            "data": [p.replace(str(ROOT) + "/", "") for p in config["dataset"]["paths"]],
            "seed": matrix["seed"],
            "runs_per_cell": matrix["runs"],
            "robustness_provenance": matrix["provenance"],
            "cells": {n: {k: c["learned"][k] for k in KEYS} for n, c in matrix["cells"].items()},
        })  # fmt: skip
    record = {
        "tried": tried,
        "provenance": {
            **provenance(),
            "command": " ".join(["python tools/robust_recipes.py", *sys.argv[1:]]),
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2) + "\n")
    return record


def expert_variants_table(folder: Path) -> str:
    """The expert among the world's variants: docking / strict / contact (%) per variant cell,
    from every matrix that measured it (the robust recipes' on their report seed, the released
    controllers' variant cells on theirs); the expert drives the same starts for each seed of a
    recipe, so a recipe's first seed stands for them."""
    columns = []
    for station in ("poly", "mono"):
        recipe = json.loads((folder / f"task1-{station}-robust.json").read_text())
        columns.append((f"Task 1 {station}, {recipe['runs_per_cell']} runs of seed "
                        f"{recipe['report_seed']}", recipe["expert"]))  # fmt: skip
        released = _released(station)
        cells = {c: v["expert"] for c, v in released["cells"].items()}
        columns.append((f"Task 1 {station}, {released['runs']} runs of seed "
                        f"{released['seed']}", cells))  # fmt: skip
    rows = ["| cell | " + " | ".join(name for name, _ in columns) + " |",
            "|---|" + "---|" * len(columns)]  # fmt: skip
    for cell in ("clean", *VARIANTS):
        shown = []
        for _, cells in columns:
            e = cells.get(cell)
            shown.append("–" if e is None else
                         f"{100 * e['success_docking']:.1f} / {100 * e['success_strict']:.1f} / "
                         f"{100 * e['station_contact_fraction']:.1f}")  # fmt: skip
        rows.append(f"| {cell} | " + " | ".join(shown) + " |")
    return "\n".join(rows)


def development_table(path: Path) -> str:
    """Docking / strict (%) per development run and cell."""
    tried = json.loads(path.read_text())["tried"]
    rows = ["| run | station | data | augmentation | network | " + " | ".join(DEV_CELLS) + " |",
            "|---|---|---|---|---|" + "---|" * len(DEV_CELLS)]  # fmt: skip
    for t in tried:
        data = " + ".join(t["data"])
        augment = ", ".join(f"{k} {v}" for k, v in t["augment"].items()) or "none"
        cells = [t["cells"].get(c) for c in DEV_CELLS]
        shown = [f"{100 * c['success_docking']:.0f} / {100 * c['success_strict']:.0f}"
                 if c else "–" for c in cells]  # fmt: skip
        rows.append(f"| {t['name']} | {t['station']} | {data} | {augment} | {t['model']} | "
                    + " | ".join(shown) + " |")  # fmt: skip
    return "\n".join(rows)


NOISE = (0.0, 0.005, 0.01, 0.02, 0.05)  # the matrix's range-noise levels (m), 0: clean


def _noise_cells(level: float) -> str:
    return "clean" if level == 0 else f"scan_noise={level:g}"


def noise_figure(folder: Path, path: Path) -> None:
    """The curve that limits strict success: docking and strict against range noise, each
    recipe (mean of its seeds, their range shaded) beside the released controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
    fig, axes = plt.subplots(1, len(records), figsize=(5.2 * len(records), 3.8), squeeze=False)
    x = [100 * level for level in NOISE]
    for ax, r in zip(axes[0], records, strict=True):
        before = _released(r["station"])["cells"]
        for key, label, colour in (("success_docking", "docking", "tab:blue"),
                                   ("success_strict", "strict", "tab:orange")):  # fmt: skip
            cells = [_noise_cells(level) for level in NOISE]
            mean = [100 * r["mean"][c][key] for c in cells]
            low = [100 * r["spread"][c][key]["min"] for c in cells]
            high = [100 * r["spread"][c][key]["max"] for c in cells]
            ax.plot(x, mean, "-o", color=colour, label=f"{r['recipe']}: {label}")
            ax.fill_between(x, low, high, color=colour, alpha=0.2)
            ax.plot(x, [100 * before[c]["learned"][key] for c in cells], "--", color=colour,
                    alpha=0.7, label=f"task1-{r['station']} (released): {label}")  # fmt: skip
        ax.set_xlabel("range noise σ (cm)")
        ax.set_ylabel("runs (%)")
        ax.set_ylim(0, 100)
        ax.set_title(f"{r['recipe']}, {r['runs_per_cell']} runs a cell, seed {r['report_seed']}",
                     fontsize=9)  # fmt: skip
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--table", type=Path)
    parser.add_argument("--development", default="", help="comma-separated run folders in --runs")
    args = parser.parse_args()
    if args.table:
        folder = args.table
        print(development_table(folder) if folder.is_file() else
              f"{table(folder)}\n\n{targets_table(folder)}")  # fmt: skip
        return 0
    if args.development:
        development(args.runs, args.development.split(","), args.out)
        print(development_table(args.out))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    recipes = sorted({p.name.rsplit("-seed", 1)[0] for p in args.runs.glob("*-seed[0-9]")})
    for recipe in recipes:
        record = recipe_record(args.runs, recipe, args.out)
        met = sum(t["met"] for t in record["targets"])
        print(f"{recipe}: {met} of {len(record['targets'])} targets met")
    noise_figure(args.out, args.out / "range-noise.png")
    print(f"{table(args.out)}\n\n{targets_table(args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
