"""The sample-efficiency curve (docs/results/sample-efficiency/) is its committed record: each
point an evaluation on the report seed, the curve the mean of its seeds, the README's table
and the figure made from them."""

from __future__ import annotations

import json
from pathlib import Path

import docquote

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "docs" / "results" / "sample-efficiency"


def _tool():
    return docquote.tool("sample_efficiency")


def test_the_curve_is_the_mean_of_its_points_on_the_report_seed():
    record = json.loads((FOLDER / "task1-poly-cnn.json").read_text())
    assert record["report_seed"] == 24680  # written in docs/results/SEEDS.md before the runs
    assert "24680" in (ROOT / "docs" / "results" / "SEEDS.md").read_text()
    runs = [c["runs"] for c in record["curve"]]
    assert runs == sorted(runs) and runs[0] <= 250 and runs[-1] >= 2000
    assert sum(c["seeds"] >= 3 for c in record["curve"]) >= 2  # three seeds at two points
    for c in record["curve"]:
        points = [p for p in record["points"] if p["runs"] == c["runs"]]
        assert len(points) == c["seeds"]
        mean = sum(p["success_docking"] for p in points) / len(points)
        assert abs(mean - c["success_docking"]) < 1e-12
        for p in points:
            assert p["evaluation_seed"] == 24680 and p["evaluation_runs"] == 1000
            made = p["evaluation_provenance"]
            assert all(made.get(k) for k in ("command", "commit", "cpu", "date"))
    assert all(record["provenance"].get(k) for k in ("command", "commit", "cpu", "date"))
    assert (FOLDER / "task1-poly-cnn.png").stat().st_size > 10_000


def test_the_readme_table_is_made_from_it():
    assert _tool().table(FOLDER) in (FOLDER / "README.md").read_text()
