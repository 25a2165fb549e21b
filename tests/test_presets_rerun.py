"""docs/results/presets-2026-12-25/: the Task 1 presets' three seeds on report seed 31415. The
page's table is made from the JSON beside it (tools/presets_rerun.py), each seed evaluated on
the same starts from weights committed under models/."""

import hashlib
import json
from pathlib import Path

import docquote

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "docs" / "results" / "presets-2026-12-25"


def test_the_table_is_made_from_the_records():
    assert docquote.tool("presets_rerun").table(FOLDER) in (FOLDER / "README.md").read_text()
    assert "| 31415 |" in (ROOT / "docs" / "results" / "SEEDS.md").read_text()


def test_each_preset_is_three_committed_seeds_on_the_report_seed():
    records = sorted(FOLDER.glob("*.json"))
    assert {p.stem for p in records} == {"task1-poly", "task1-mono"}
    for path in records:
        r = json.loads(path.read_text())
        assert sorted(s["seed"] for s in r["seeds"]) == [0, 1, 2]
        strict = [s["success_strict"] for s in r["seeds"]]
        assert abs(sum(strict) / 3 - r["success_strict"]) < 1e-12
        for s in r["seeds"]:
            assert s["evaluation_seed"] == 31415 and s["runs"] == 2000
            assert s["demonstration_runs"] == 2000 and s["data_seed"] == 0
            weights = ROOT / s["checkpoint"]
            assert weights.is_file() and str(weights.relative_to(ROOT)).startswith("models/")
            assert hashlib.sha256(weights.read_bytes()).hexdigest() == s["weights_sha256"]
            made = s["evaluation_provenance"]
            assert all(made.get(k) for k in ("command", "commit", "cpu", "date"))
        assert all(r["provenance"].get(k) for k in ("command", "commit", "cpu", "date"))
