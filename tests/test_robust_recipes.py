"""The robust recipes' table (docs/results/robust/README.md) is made from the JSON committed
beside it, one per recipe: three training seeds' robustness matrices on the report seed, their
weights under models/robust/, and the issue's targets checked from the figures."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import docquote
import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "docs" / "results" / "robust"
RECORDS = sorted(FOLDER.glob("*.json"))


def _tool():
    return docquote.tool("robust_recipes")


@pytest.mark.parametrize("path", RECORDS, ids=[p.stem for p in RECORDS])
def test_each_record_is_its_seeds_and_checks_its_targets(path):
    tool = _tool()
    r = json.loads(path.read_text())
    assert r["report_seed"] == 51515  # written in docs/results/SEEDS.md before the runs
    assert len(r["seeds"]) >= 3  # mean and spread over training seeds
    for cell, mean in r["mean"].items():
        values = [s["cells"][cell]["success_docking"] for s in r["seeds"]]
        assert abs(sum(values) / len(values) - mean["success_docking"]) < 1e-12, cell
    assert set(tool.TABLE_CELLS) <= set(r["mean"])  # the whole matrix was run
    assert r["targets"] == tool._targets(r["station"], r["mean"])  # verdicts from the figures
    for seed in r["seeds"]:
        weights = ROOT / seed["weights"]
        assert hashlib.sha256(weights.read_bytes()).hexdigest() == seed["weights_sha256"]
        assert weights.stat().st_size < 5 * 2**20
        made = seed["robustness_provenance"]
        assert all(made.get(k) for k in ("command", "commit", "cpu", "date"))
        assert "--seed 51515" in made["command"]
    assert all(r["provenance"].get(k) for k in ("command", "commit", "cpu", "date"))


def test_the_readme_table_is_made_from_them():
    assert RECORDS, "no robust recipe measured"
    assert _tool().table(FOLDER) in (FOLDER / "README.md").read_text()


def test_the_development_table_is_its_record():
    """docs/ROBUSTNESS.md's table of what was tried is the development record, which names each
    run's data, augmentation, network, seed and the command of its matrix."""
    record = FOLDER / "development" / "dev-4242.json"
    data = json.loads(record.read_text())
    assert all(data["provenance"].get(k) for k in ("command", "commit", "cpu", "date"))
    for tried in data["tried"]:
        assert tried["seed"] == 4242 and "--seed 4242" in tried["robustness_provenance"]["command"]
    page = (ROOT / "docs" / "ROBUSTNESS.md").read_text()
    assert _tool().development_table(record) in page


@pytest.mark.parametrize("name", ["task1-poly-robust", "task1-mono-robust"])
def test_the_released_robust_controllers_are_seed_0_with_their_matrix(name):
    """Released beside the precise ones by the rule written in SEEDS.md (training seed 0);
    the card's robustness table is the published matrix of that seed."""
    from training.net.checkpoint import load_checkpoint
    from training.stages.release import robustness_section

    folder = ROOT / "models" / name
    assert (folder / "checkpoint.safetensors").stat().st_size < 5 * 2**20
    info = load_checkpoint(folder).info
    assert info["train"]["seed"] == 0 and info["model"]["repair_gaps"] == 3
    matrix = json.loads((FOLDER / "release" / name / "robustness.json").read_text())
    assert matrix["seed"] == 51515
    assert robustness_section(matrix) in (folder / "README.md").read_text()
    record = json.loads((FOLDER / f"{name}.json").read_text())
    seed0 = next(s for s in record["seeds"] if s["seed"] == 0)
    assert seed0["cells"]["clean"] == {
        k: matrix["cells"]["clean"]["learned"][k] for k in seed0["cells"]["clean"]
    }


def test_the_expert_among_the_variants_and_the_released_controllers_there_are_their_records():
    """docs/ROBUSTNESS.md's variant tables and figures come from the matrices: the robust
    recipes' and the released controllers' variant cells (variants.json, on their report seed)."""
    page = (ROOT / "docs" / "ROBUSTNESS.md").read_text()
    assert _tool().expert_variants_table(FOLDER) in page
    released = ROOT / "docs" / "results" / "release-2026-12-25"
    poly = json.loads((released / "task1-poly" / "variants.json").read_text())
    mono = json.loads((released / "task1-mono" / "variants.json").read_text())
    assert poly["seed"] == mono["seed"] == 77001 and poly["runs"] == mono["runs"] == 100
    assert "--seed 77001" in poly["provenance"]["command"]
    docking = {c: round(100 * v["learned"]["success_docking"]) for c, v in poly["cells"].items()}
    said = (
        f"polychrome one docks in {docking['station_scale=0.9']} % of runs at scale 0.9, "
        f"{docking['station_scale=1.1']} % at 1.1, {docking['station_palette=swapped']} % at "
        f"the swapped palette and {docking['distractors=4']} % among 4 distractors"
    )
    assert said in " ".join(page.split())
    palettes = [c for c in mono["cells"] if c.startswith("station_palette")]
    assert all(mono["cells"][c]["learned"]["success_docking"] == 0 for c in palettes)
