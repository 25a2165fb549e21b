"""The pretrained controllers in models/: small, loadable, with a card, and they still dock."""

import json
from pathlib import Path

import pytest

from training.net.checkpoint import load_checkpoint
from training.stages.config import EvaluateConfig
from training.stages.evaluate import evaluate

MODELS = Path(__file__).resolve().parent.parent / "models"
SHIPPED = {"task1-poly": ("fixed_goal", "poly"), "task1-mono": ("fixed_goal", "mono"),
           "task2-poly": ("ring_goal", "poly")}  # fmt: skip


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_controller_is_small_and_describes_itself(name):
    folder = MODELS / name
    weights = folder / "checkpoint.safetensors"
    assert weights.stat().st_size < 5_000_000
    info = load_checkpoint(folder).info
    assert (info["dataset"]["task"], info["dataset"]["station"]) == SHIPPED[name]
    card = (folder / "README.md").read_text()
    measured = json.loads((folder / "metrics.json").read_text())["learned"]
    assert f"{100 * measured['success_docking']:.1f} %" in card  # the card states what was measured
    assert "Over 3 training seeds" in card and "marxbot-mj evaluate --model" in card


@pytest.mark.parametrize("name", ["task1-poly", "task1-mono"])
def test_a_shipped_task1_controller_still_docks(name, tmp_path):
    """A few fresh starts: far fewer than the card's 2000, so the bound is loose (a controller
    docking ≥ 90 % fails it with probability < 10⁻⁴); it catches a broken load or model."""
    metrics = evaluate(MODELS / name, tmp_path, EvaluateConfig(runs=40, seed=31, demos=False,
                                                               figures=False))  # fmt: skip
    assert metrics["learned"]["success_docking"] >= 0.7
