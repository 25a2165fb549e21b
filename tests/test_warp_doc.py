"""docs/WARP.md's agreement figures are its committed measurement's
(docs/benchmarks/warp_agreement.json, made by tools/warp_agreement.py), and the measurement
stays inside what tests/test_warp_backend.py allows."""

import json
from pathlib import Path

from docquote import one_line, render

ROOT = Path(__file__).resolve().parent.parent
SOURCE = "docs/benchmarks/warp_agreement.json"
TEXT = (
    "Measured by `⟨command|⟩` at commit ⟨commit|⟩ on ⟨cpu|⟩, ⟨date|⟩",
    "mujoco-warp ⟨closed_loop/simulation/mujoco-warp|⟩, warp-lang "
    "⟨closed_loop/simulation/warp-lang|⟩",
    "(⟨open_loop/runs|d⟩ runs; 16 in the test)",
    "**≤ ⟨open_loop/pose_gap_m_after_50|.1e⟩ m and ≤ ⟨open_loop/yaw_gap_rad_after_50|.1e⟩ rad** "
    "after ⟨open_loop/steps|d⟩ steps (⟨open_loop/pose_gap_m_after_10|.1e⟩ m after 10)",
    "distances within **⟨open_loop/scan_distance_gap_m|.1e⟩ m**",
    "the colours of ⟨open_loop/rays_colour_differs|d⟩ of ⟨open_loop/rays|sp⟩ rays differ",
    "Station contacts differ at ⟨open_loop/contact_steps_differ|d⟩ steps.",
    "the same ⟨closed_loop/runs|d⟩ runs, ⟨closed_loop/reached_mujoco|d⟩ reached on MuJoCo): the "
    "success verdicts of ⟨closed_loop/verdicts_differ|d⟩ runs differ and the lengths of "
    "⟨closed_loop/lengths_differ|d⟩",
    "final positions within ⟨closed_loop/final_position_gap_m|.1e⟩ m.",
)


def test_the_page_quotes_its_measurement():
    record = json.loads((ROOT / SOURCE).read_text())
    page = one_line((ROOT / "docs" / "WARP.md").read_text())
    for text in TEXT:
        expected = one_line(render(text, record))
        assert expected in page, f"docs/WARP.md should say {expected!r} ({SOURCE})"
    assert record["commit"] and record["cpu"] and record["date"]
    assert record["closed_loop"]["simulation"]["backend"] == "warp"


def test_the_measurement_is_within_the_tests_tolerances():
    """The test's bounds are ten times the measurement: a re-measurement that grew past them
    would make the slow test fail on the machine that measured it."""
    record = json.loads((ROOT / SOURCE).read_text())
    loop, closed = record["open_loop"], record["closed_loop"]
    assert loop["pose_gap_m_after_50"] < 2e-5 and loop["yaw_gap_rad_after_50"] < 2e-5
    assert loop["scan_distance_gap_m"] < 2e-5
    assert loop["rays_colour_differs"] <= 1e-3 * loop["rays"]
    assert closed["verdicts_differ"] == 0 and closed["reached_mujoco"] > closed["runs"] // 2
