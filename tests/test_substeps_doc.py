"""docs/SUBSTEPS.md quotes docs/benchmarks/substeps.json (tools/substeps_study.py): every table
row and every figure in its prose is formatted here from the JSON, as the doc writes it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "SUBSTEPS.md"
RESULTS = ROOT / "docs" / "benchmarks" / "substeps.json"
TOOL = ROOT / "tools" / "substeps_study.py"
SETTINGS = ("10", "5", "2")


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def num(x: float) -> str:
    return f"{x:.1f}"


def rate(x: float) -> str:
    return f"{x:,.0f}"


def ratio(x: float) -> str:
    return f"{x:.2f}×"


def verdict(passes: bool) -> str:
    return "pass" if passes else "**fail**"


def row(*cells: str) -> str:
    return "| " + " | ".join(cells) + " |"


@pytest.fixture(scope="module")
def record() -> dict:
    return json.loads(RESULTS.read_text())


def motion_rows(r: dict) -> list[str]:
    m = r["motion"]
    rows = []
    for k in SETTINGS:
        s, rnd = m[k]["summary"], m[k]["random"]
        rows.append(row(k, f"{s['checks_passed']} of {s['checks']}",
                        f"{num(s['max_vs_unicycle_mm'])} / {num(s['max_vs_unicycle_mrad'])}",
                        f"{num(s['max_vs_10_mm'])} / {num(s['max_vs_10_mrad'])}",
                        num(rnd["max_height_mm"]), num(rnd["max_tilt_mrad"]),
                        f"{num(rnd['step_vs_arc_mm']['median'])} / "
                        f"{num(rnd['step_vs_arc_mrad']['median'])}",
                        str(s["warnings"])))  # fmt: skip
    for name in m["10"]["drives"]:
        cells = []
        for k in SETTINGS:
            d = m[k]["drives"][name]
            mark = "" if d["test_passes"] is None else f", {verdict(d['test_passes'])}"
            cells.append(f"{num(d['vs_unicycle_mm'])} / {num(d['vs_unicycle_mrad'])}, "
                         f"{num(d['wheel_speed_error_pct'])} %{mark}")  # fmt: skip
        rows.append(row(name, *cells))
    for name in m["10"]["station"]:
        cells = []
        for k in SETTINGS:
            s = m[k]["station"][name]
            cells.append(f"{num(s['from_face_mm'])} / {num(s['moving_last_half_s_mm'])}, "
                         f"{verdict(s['test_passes'])}")  # fmt: skip
        rows.append(row(name, *cells))
    return rows


def outcome_rows(r: dict) -> list[str]:
    rows = []
    for key, name in (("task1_expert", "Task 1 expert"), ("task2_expert", "Task 2 expert"),
                      ("controller", "task1-poly")):  # fmt: skip
        for k in SETTINGS:
            o = r[key][k]
            rows.append(row(name, k, pct(o["docking"]), pct(o["strict"]),
                            pct(o["station_contact"]), num(o["median_steps_to_goal"])))  # fmt: skip
    return rows


def spread(r: dict, k: str, what: str) -> str:
    """The per-round ratios to 10 substeps, lowest to highest."""
    mine, base = r["speed"][k]["rounds"][what], r["speed"]["10"]["rounds"][what]
    ratios = [a / b for a, b in zip(mine, base, strict=True)]
    return f"{min(ratios):.2f}–{max(ratios):.2f}"


def speed_rows(r: dict) -> list[str]:
    rows = []
    for k in SETTINGS:
        s = r["speed"][k]
        rows.append(row(k, rate(s["generate_control_steps_per_s"]),
                        f"{ratio(s['generate_vs_10'])} ({spread(r, k, 'generate')})",
                        rate(s["bare_control_steps_per_s"]),
                        f"{ratio(s['bare_vs_10'])} ({spread(r, k, 'bare')})",
                        f"{s['generate_vs_bare']:.2f}",
                        rate(r["task2_expert"][k]["control_steps_per_s"]),
                        rate(r["controller"][k]["control_steps_per_s"])))  # fmt: skip
    return rows


def standard_error(p: float, n: int) -> float:
    """Binomial standard error of a success fraction, in percentage points."""
    return 100 * (p * (1 - p) / n) ** 0.5


def prose(r: dict) -> list[str]:
    """The figures the doc's text quotes."""
    m, s, t1, t2, c = r["motion"], r["speed"], r["task1_expert"], r["task2_expert"], r["controller"]
    p = r["provenance"]
    return [
        f"`{p['command']}`", p["commit"], p["cpu"], p["date"],
        f"seed {r['seed']}", f"{t1['10']['runs']} Task 1 runs", f"{t2['10']['runs']} Task 2 runs",
        f"{c['10']['runs']} runs of the controller", f"{r['rounds']} rounds",
        f"{r['machine']['cores']} cores", f"{r['wall_seconds']:.0f} s",
        ratio(s["5"]["generate_vs_10"]), ratio(s["2"]["generate_vs_10"]),
        ratio(s["5"]["bare_vs_10"]), ratio(s["2"]["bare_vs_10"]),
        f"{m['5']['summary']['checks_passed']} of {m['5']['summary']['checks']}",
        f"{m['2']['summary']['checks_passed']} of {m['2']['summary']['checks']}",
        f"{num(m['5']['random']['max_tilt_mrad'])} mrad",
        f"{num(m['2']['random']['max_tilt_mrad'])} mrad",
        f"{num(m['2']['random']['max_height_mm'])} mm",
        f"{num(m['2']['summary']['max_vs_10_mrad'])} mrad",
        f"{num(m['5']['summary']['max_vs_10_mm'])} mm",
        pct(c["10"]["docking"]), pct(c["5"]["docking"]), pct(c["2"]["docking"]),
        pct(c["10"]["strict"]), pct(c["5"]["strict"]), pct(c["2"]["strict"]),
        num(t1["10"]["median_steps_to_goal"]), num(t1["2"]["median_steps_to_goal"]),
        f"{standard_error(c['10']['strict'], c['10']['runs']):.1f} points",
        f"{s['10']['generate_vs_bare']:.2f} of generation's time",
    ]  # fmt: skip


def doc_data_rows(text: str) -> list[str]:
    """The doc's table rows, less each table's header and separator."""
    lines = text.splitlines()
    separators = {i for i, line in enumerate(lines) if line.startswith("|---")}
    return [
        line
        for i, line in enumerate(lines)
        if line.startswith("|") and i not in separators and i + 1 not in separators
    ]


def test_every_table_row_is_the_json_formatted(record):
    expected = motion_rows(record) + outcome_rows(record) + speed_rows(record)
    rows = doc_data_rows(DOC.read_text())
    missing = [line for line in expected if line not in rows]
    assert not missing, "rows the JSON gives that the doc lacks:\n" + "\n".join(missing)
    stray = [line for line in rows if line not in expected]
    assert not stray, "doc rows that are not the JSON's:\n" + "\n".join(stray)


def test_the_prose_quotes_the_json(record):
    text = DOC.read_text()
    missing = [figure for figure in prose(record) if figure not in text]
    assert not missing, missing


def test_the_study_covers_the_three_settings_on_a_development_seed(record):
    assert record["settings"] == [10, 5, 2]
    assert record["seed"] == 4242  # docs/results/SEEDS.md: a development seed
    assert record["motion"]["10"]["summary"]["checks_passed"] == 13  # the default passes all


def test_the_tool_answers_help():
    done = subprocess.run([sys.executable, str(TOOL), "--help"], capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    for option in ("--json", "--runs", "--threads"):
        assert option in done.stdout
