"""docs/results/expert-level/: what was tried towards Task 1 at the expert's level. Its table is
made from the committed development record (tools/expert_level.py), whose every row is an
evaluation on development seed 4242, and the page claims no target it does not show."""

import json
from pathlib import Path

import docquote

FOLDER = Path(__file__).resolve().parents[1] / "docs" / "results" / "expert-level"


def test_the_table_is_made_from_the_record():
    record = json.loads((FOLDER / "development-4242.json").read_text())
    page = (FOLDER / "README.md").read_text()
    assert docquote.tool("expert_level").table(FOLDER / "development-4242.json") in page
    assert record["role"] == "development"
    assert all(record.get(k) for k in ("command", "commit", "cpu", "date"))
    for entry in record["entries"]:
        assert entry["evaluation_seed"] == 4242 and entry["evaluation_runs"] == 1000
        assert entry["expert_strict"] == 1.0
        made = entry["evaluation_provenance"]
        assert all(made.get(k) for k in ("command", "commit", "cpu", "date"))
        assert len(entry["training_seeds"]) == entry["networks"]


def test_the_page_says_the_target_is_not_met_as_the_figures_show():
    record = json.loads((FOLDER / "development-4242.json").read_text())
    page = " ".join((FOLDER / "README.md").read_text().split())
    assert max(e["success_strict"] for e in record["entries"]) < 0.95
    assert "**Not met.**" in page
    by_what = {e["what"]: e for e in record["entries"]}
    ensemble = by_what["ensemble of the three (--model A,B,C)"]
    members = [by_what[f"cnn, seed {s}"]["success_strict"] for s in (0, 1, 2)]
    assert ensemble["success_strict"] > max(members)  # "more runs than its best member"
    more = [by_what[f"cnn on 4× the demonstrations, seed {s}"] for s in (0, 1, 2)]
    assert min(e["success_docking"] for e in more) >= 0.995  # docking at the target
    assert min(e["success_strict"] for e in more) < min(members) < max(members)
    assert max(e["success_strict"] for e in more) < 0.95  # "not there"
    assert ensemble["success_strict"] > max(members)
    big = by_what["ensemble of those three"]["success_strict"]
    assert sum(e["success_strict"] for e in more) / 3 < big < max(e["success_strict"] for e in more)


def test_the_report_seed_figures_it_quotes_are_the_families_records():
    families = FOLDER.parent / "policy-families"
    ensemble = json.loads((families / "ensemble-cnn-fixed_goal-poly.json").read_text())
    cnn = json.loads((families / "cnn-fixed_goal-poly.json").read_text())
    low, high = cnn["spread"]["success_strict"]["min"], cnn["spread"]["success_strict"]["max"]
    said = (f"the same ensemble gives {100 * ensemble['success_strict']:.1f} % against "
            f"{100 * low:.1f}–{100 * high:.1f} %")  # fmt: skip
    assert said in " ".join((FOLDER / "README.md").read_text().split())
