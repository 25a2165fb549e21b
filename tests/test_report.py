"""The experiment report's summary over training seeds."""

import json

from training.stages.presets import OURS, Preset, Training
from training.stages.report import _dagger_rows, _seed_groups, _seed_rows


def _result(name: str, seed: int, docking: float, median_m: float) -> dict:
    learned = {
        "success_docking": docking,
        "success_strict": 0.5,
        "final_position_error_m": {"median": median_m, "p90": 0.02},
        "final_heading_error_rad": {"median": 0.01},
        "station_contact_fraction": 0.0,
    }
    return {
        "training": Training(name, OURS, train={"seed": seed}),
        "closed_loop": {"learned": learned},
    }


def test_seeds_of_one_network_are_summarised_as_mean_and_spread():
    results = [
        _result("net-seed0", 0, 0.90, 0.004),
        _result("net-seed1", 1, 0.96, 0.006),
        _result("net-seed2", 2, 0.93, 0.005),
        _result("other", 0, 0.10, 0.5),  # no seeds: no summary row
    ]
    groups = _seed_groups(results)
    assert list(groups) == ["net"] and len(groups["net"]) == 3
    preset = Preset("p", "seeds", tuple(r["training"] for r in results))
    row = _seed_rows(preset, groups)[2]
    assert row.startswith("| net | 0, 1, 2 | 93.0 ± 3.0 [90.0, 96.0] |")
    assert "5.00 ± 1.00 [4.00, 6.00]" in row  # median position error, mm


def test_dagger_trainings_list_their_rounds_as_dagger_json_records_them(tmp_path):
    rounds = [
        {"round": k, "beta": b, "samples_aggregated": n, "success_docking": d,
         "success_strict": 0.0, "final_position_error_m": e, "station_contact_fraction": c}
        for k, b, n, d, e, c in [(0, 1.0, 1000, 0.7, 0.013, 0.09), (1, 0.5, 1500, 0.8, 0.011, 0.05)]
    ]  # fmt: skip
    config = {"eval_runs": 500, "eval_seed": 1007, "runs_per_round": 1000}
    folder = tmp_path / "net-seed0" / "dagger"
    folder.mkdir(parents=True)
    (folder / "dagger.json").write_text(json.dumps({"config": config, "rounds": rounds}))
    results = [
        {"training": Training("net-seed0", OURS, dagger_rounds=1)},
        {"training": Training("plain", OURS)},  # not DAgger: no rows
    ]
    rows = _dagger_rows(results, tmp_path)
    assert "500 starts of seed 1007" in rows[0]
    assert rows[4:] == [
        "| net-seed0 | 0 | 1 | 1,000 | 70.0% | 0.0% | 1.30 cm | 9.0% |",
        "| net-seed0 | 1 | 0.5 | 1,500 | 80.0% | 0.0% | 1.10 cm | 5.0% |",
    ]
    assert _dagger_rows(results[1:], tmp_path) == []
