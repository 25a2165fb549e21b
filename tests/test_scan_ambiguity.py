"""docs/results/task2-mono/: why Task 2 is hard on the monochrome station. The page quotes its
committed measurement (scan_ambiguity.json, made by tools/scan_ambiguity.py), and the twin test
behind it gives what the station's square outline implies on poses chosen by hand."""

import json
from pathlib import Path

import numpy as np
from docquote import one_line, render, tool

ROOT = Path(__file__).resolve().parent.parent
FOLDER = ROOT / "docs" / "results" / "task2-mono"
RING, FIXED = "datasets/ring/stations", "datasets/fixed/stations"
TEXT = (
    f"| Task 2 (ring goals, the 'replanning' expert) | ⟨{RING}/mono/twin_fraction|%.1f⟩ % | "
    f"⟨{RING}/poly/twin_fraction|%.1f⟩ % | ⟨{RING}/mono/by_sector/back/twin_fraction|%.0f⟩ / "
    f"⟨{RING}/mono/by_sector/side/twin_fraction|%.0f⟩ / "
    f"⟨{RING}/mono/by_sector/front/twin_fraction|%.1f⟩ % | "
    f"⟨{RING}/mono/goal_twin_fraction|%.1f⟩ % |",
    f"| Task 1 (the docking pose, the 'smooth' expert) | ⟨{FIXED}/mono/twin_fraction|%.1f⟩ % | "
    f"⟨{FIXED}/poly/twin_fraction|%.1f⟩ % | ⟨{FIXED}/mono/by_sector/back/twin_fraction|%.0f⟩ / "
    f"⟨{FIXED}/mono/by_sector/side/twin_fraction|%.0f⟩ / "
    f"⟨{FIXED}/mono/by_sector/front/twin_fraction|%.1f⟩ % | "
    f"⟨{FIXED}/mono/goal_twin_fraction|%.1f⟩ % |",
    f"ambiguous.** ⟨{RING}/mono/goal_twin_fraction|%.0f⟩ % of the ring goals are twin poses",
    f"would be a median ⟨{RING}/mono/goal_gap_median_m|.2f⟩ m away in the robot's frame",
    f"⟨{FIXED}/mono/twin_fraction|%.0f⟩ % of its states are twins too",
    f"twins are states ⟨{RING}/poly/twin_radius_min_m|.2f⟩ m or more away where at most "
    f"⟨{RING}/poly/twin_hit_rays_max|d⟩ rays reach the station; the monochrome ones are as near as "
    f"⟨{RING}/mono/twin_radius_min_m|.2f⟩ m, seeing up to ⟨{RING}/mono/twin_hit_rays_max|d⟩ rays",
    f"Over the first ⟨{RING}/mono/memory/runs|d⟩ Task 2 runs, every step: only "
    f"⟨{RING}/mono/memory/twin_states_after_a_telling_scan|%.0f⟩ % of the monochrome twin states",
    f"of the ⟨{RING}/mono/memory/runs_ending_at_a_twin|d⟩ runs that end at a twin pose, "
    f"⟨{RING}/mono/memory/of_them_after_a_telling_scan|%.0f⟩ % had seen such a scan",
)


def test_the_page_quotes_its_measurement():
    record = json.loads((FOLDER / "scan_ambiguity.json").read_text())
    page = one_line((FOLDER / "README.md").read_text())
    for text in TEXT:
        expected = one_line(render(text, record))
        assert expected in page, f"the page should say {expected!r}"
    assert all(record.get(k) for k in ("command", "commit", "cpu", "date"))
    for name in record["datasets"]:
        assert (FOLDER / f"scan_ambiguity-{name}.png").stat().st_size > 10_000


def test_a_wall_seen_from_behind_or_beside_is_the_same_wall_in_mono_only():
    ambiguity = tool("scan_ambiguity")
    poses = np.array([
        [-1.0, 0.0, 0.0],  # behind the station, facing its back wall
        [1.2, 0.0, np.pi],  # in front of the opening, facing it
        [0.03, 1.0, -np.pi / 2],  # beside it, facing its left wall
    ])  # fmt: skip
    mono = ambiguity.twins(poses, "mono", 0.001)
    # Behind: its turns by 90 and 270 degrees face a side wall from as far; 180 faces the opening.
    assert mono[0].tolist() == [True, False, True]
    assert not mono[1].any()  # the opening is seen: no turn gives its ranges
    assert mono[2].tolist() == [True, True, False]  # turned 270 degrees: facing the opening
    assert not ambiguity.twins(poses, "poly", 0.001).any()  # each wall its own colour


def test_turning_about_the_centre_is_a_rotation():
    ambiguity = tool("scan_ambiguity")
    centre = ambiguity.square_centre()
    assert np.allclose(centre, [0.03, 0.0])
    pose = np.array([[1.03, 0.0, 0.0]])
    np.testing.assert_allclose(ambiguity.turned(pose, 1, centre), [[0.03, 1.0, np.pi / 2]])
    np.testing.assert_allclose(ambiguity.turned(pose, 4, centre), pose, atol=1e-12)
