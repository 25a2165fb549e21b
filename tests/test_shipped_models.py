"""The pretrained controllers in models/: small, loadable, with a card, and they still drive as
their report says. Each is driven on fresh starts (a development seed, not the report's) and
must dock and meet the strict tolerance within three standard errors of the rates measured on
the report seed (docs/results/release-2026-12-25/), a point more for the seeds' difference: a
controller that lost a few points fails."""

import json
import math
from pathlib import Path

import pytest

from training.net.checkpoint import load_checkpoint
from training.stages.config import EvaluateConfig
from training.stages.evaluate import evaluate

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
REPORTS = ROOT / "docs" / "results" / "release-2026-12-25"
SHIPPED = {"task1-poly": ("fixed_goal", "poly"), "task1-mono": ("fixed_goal", "mono"),
           "task2-poly": ("ring_goal", "poly")}  # fmt: skip
SEED = 31  # a development seed (docs/results/SEEDS.md)


def _reported(name: str) -> dict:
    return json.loads((REPORTS / name / "metrics.json").read_text())["learned"]


def _floor(rate: float, runs: int) -> float:
    """Three standard errors of a rate measured on `runs` fresh starts below it, and a point."""
    return rate - 3 * math.sqrt(rate * (1 - rate) / runs) - 0.01


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_controller_is_small_and_describes_itself(name):
    folder = MODELS / name
    assert (folder / "checkpoint.safetensors").stat().st_size < 5_000_000
    info = load_checkpoint(folder).info
    assert (info["dataset"]["task"], info["dataset"]["station"]) == SHIPPED[name]
    card = (folder / "README.md").read_text()
    reported = _reported(name)
    for key in ("success_docking", "success_strict"):
        assert f"{100 * reported[key]:.1f} %" in card, key  # the card quotes its report
    assert "90125" in card and "marxbot-mj evaluate --model" in card


def _drive(name: str, runs: int, tmp_path: Path) -> None:
    config = EvaluateConfig(runs=runs, seed=SEED, demos=False, figures=False)
    learned = evaluate(MODELS / name, tmp_path, config)["learned"]
    reported = _reported(name)
    for key in ("success_docking", "success_strict"):
        floor = _floor(reported[key], runs)
        assert learned[key] >= floor, f"{key} {learned[key]:.3f} < {floor:.3f} on {runs} runs"


@pytest.mark.parametrize("name", ["task1-poly", "task1-mono"])
def test_a_shipped_task1_controller_drives_as_reported(name, tmp_path):
    _drive(name, 100, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_controller_drives_as_reported_on_more_starts(name, tmp_path):
    _drive(name, 400, tmp_path)
