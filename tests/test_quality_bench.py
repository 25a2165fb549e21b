"""`bench train-to-quality` at a tiny size: one entry per row with the paper's R² and the time
(null when not reached); it stops a row's training at its deadline."""

import pytest

from marxbot_mj.data.dataset import Dataset
from training.studies.quality_bench import ROWS, bench_train_to_quality


def test_the_rows_are_the_papers_four():
    assert [r.name for r in ROWS] == [
        "baseline",
        "maxpool+dropout",
        "maxpool+dropout-smoothl1",
        "maxpool+dropout-poly",
    ]


def test_a_tiny_benchmark_reports_every_row_it_was_asked_for(tmp_path):
    said = []
    result = bench_train_to_quality(
        rows=["baseline"], max_minutes=0.001, data_runs=12, data_root=tmp_path, log=said.append
    )
    [entry] = result["networks"]
    # the paper's labels by default: its law's wheel speeds before the clamp
    assert (result["expert"], result["target"]) == ("paper", "expert_command")
    [folder] = [p.parent for p in tmp_path.glob("*/summary.json")]  # the dataset it trained on
    assert Dataset.open(folder).config["expert"] == "paper"
    assert entry["network"] == "baseline" and entry["paper_r2_original"] == [0.997, 0.538]
    assert entry["epochs_run"] == 1  # stopped at the deadline after its first epoch
    assert entry["seconds_to_paper_r2"] is None or entry["seconds_to_paper_r2"] > 0
    assert len(entry["best_r2_original"]) == 2 and "baseline" in said[0]
    for half, best in zip(("linear", "angular"), entry["best_r2_original"], strict=True):
        seconds = entry[f"seconds_to_paper_r2_{half}"]
        # reached exactly when the best score of that half is the paper's or better
        assert (seconds is not None) == (best >= entry["paper_r2_original"][half == "angular"])
    clamped = bench_train_to_quality(
        rows=["baseline"], max_minutes=0.001, data_runs=12, data_root=tmp_path,
        log=lambda _: None, target="expert_command_clamped",
    )  # fmt: skip
    assert clamped["target"] == "expert_command_clamped"
    # the same data with the clamped label is another regression problem: other scores
    assert clamped["networks"][0]["best_r2_original"] != entry["best_r2_original"]
    with pytest.raises(ValueError, match="unknown rows"):
        bench_train_to_quality(rows=["resnet"], data_root=tmp_path)
