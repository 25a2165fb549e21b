"""The policy families' table (docs/results/policy-families/README.md) is made from the JSON
committed beside it, one per family and task, each with what the issue asks of it."""

from __future__ import annotations

import json
from pathlib import Path

import docquote

FOLDER = Path(__file__).resolve().parents[1] / "docs" / "results" / "policy-families"


def _tool():
    return docquote.tool("policy_families")


def _family_weights() -> set[str]:
    records = [json.loads(p.read_text()) for p in FOLDER.glob("*.json")]
    return {s["weights"] for r in records for s in r.get("seeds", [])}


def test_each_record_has_the_figures_and_their_provenance():
    records = sorted(FOLDER.glob("*.json"))
    assert len(records) >= 3  # the default network, one with memory, action chunking
    assert sum("seeds" in json.loads(p.read_text()) for p in records) >= 3
    for path in records:
        r = json.loads(path.read_text())
        for key in ("policy", "task", "success_docking", "success_strict"):
            assert key in r, (path.name, key)
        assert 0 <= r["success_strict"] <= r["success_docking"] <= 1
        if "ensemble_of" in r:  # one ensemble of a family's seeds: its members are theirs
            assert len(r["ensemble_of"]) >= 2 and set(r["ensemble_of"]) <= _family_weights()
            assert r["spread"] is None
        else:
            assert len(r["seeds"]) >= 3  # mean and spread over training seeds
            mean = sum(s["success_docking"] for s in r["seeds"]) / len(r["seeds"])
            assert abs(mean - r["success_docking"]) < 1e-12
        assert r["report_seed"] == 60606  # written in docs/results/SEEDS.md before the runs
        for made in (r["provenance"], r["evaluation_provenance"]):
            assert all(made.get(k) for k in ("command", "commit", "cpu", "date")), path.name


def test_the_readme_table_is_made_from_them():
    text = (FOLDER / "README.md").read_text()
    assert _tool().table(FOLDER) in text
    assert "60606" in (FOLDER.parents[0] / "SEEDS.md").read_text()


def test_the_weights_behind_every_mean_are_committed_and_load():
    import hashlib

    from training.stages.policy import NetworkPolicy

    for path in sorted(FOLDER.glob("*.json")):
        for seed in json.loads(path.read_text()).get("seeds", []):
            weights = FOLDER.parents[2] / "models" / "families" / seed["weights"]
            assert weights.stat().st_size <= 5e6, weights  # the bound per checkpoint
            assert hashlib.sha256(weights.read_bytes()).hexdigest() == seed["weights_sha256"]
            assert NetworkPolicy.from_checkpoint(weights).info["dataset"]["station"] == "poly"
