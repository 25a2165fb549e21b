"""The scripts in tools/ (the docs' figures, the restructuring fingerprints) still run: each
compiles against today's packages and answers --help (a stale import fails here)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parent.parent / "tools"


@pytest.mark.parametrize(
    "script",
    [
        "expert_eval.py",
        "fingerprint.py",
        "unicycle_study.py",
        "verify_cost.py",
        "card_report.py",
        "expert_rates.py",
        "published.py",
        "substeps_study.py",
        "policy_families.py",
        "scan_ambiguity.py",
        "expert_level.py",
        "presets_rerun.py",
        "sample_efficiency.py",
    ],
)
def test_a_tool_answers_help(script):
    done = subprocess.run(
        [sys.executable, str(TOOLS / script), "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout


def test_the_figure_script_imports(tmp_path):
    code = f"import sys; sys.path.insert(0, {str(TOOLS)!r}); import expert_figures; print('ok')"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_the_verify_cost_quoted_is_its_committed_record():
    import json

    docs = TOOLS.parent / "docs"
    record = json.loads((docs / "reliability" / "verify_cost.json").read_text())
    text = " ".join((docs / "RELIABILITY.md").read_text().split())
    assert {"command", "commit", "cpu", "date"} <= set(record)
    quoted = (
        f"for {record['runs']} runs ({record['steps']} steps): verifying adds "
        f"{record['verify_cost_s']} s to opening, against {record['read_every_step_s']} s"
    )
    assert quoted in text and record["cpu"] in text and record["date"] in text
