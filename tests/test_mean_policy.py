"""A model ensemble (`--model A,B,C`, training/stages/mean_policy.py) drives with the mean of
its members' commands, batch-invariant as they are, and refuses members trained for another
task or station."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from training.stages.mean_policy import MeanPolicy, ensemble_digest, member_paths
from training.stages.policy import NetworkPolicy

MODELS = Path(__file__).resolve().parents[1] / "models"
MEMBERS = [MODELS / "families" / f"cnn-seed{s}.safetensors" for s in (0, 1, 2)]


def _observations(n: int, seed: int) -> SimpleNamespace:
    random = np.random.default_rng(seed)
    return SimpleNamespace(
        scan_distance=random.uniform(0.05, 3.0, (n, 180)).astype(np.float32),
        scan_colour=random.integers(0, 256, (n, 180, 3), dtype=np.uint8),
        goal=np.zeros((n, 4), np.float32),
    )


def test_the_command_is_the_mean_of_the_members_commands():
    obs = _observations(70, seed=3)
    ensemble = MeanPolicy.from_checkpoints(MEMBERS)
    each = [NetworkPolicy.from_checkpoint(p)(obs) for p in MEMBERS]
    np.testing.assert_array_equal(ensemble(obs), (each[0] + each[1] + each[2]) / 3)
    assert not np.array_equal(each[0], each[1])  # other seeds: other commands
    assert np.all(np.abs(ensemble(obs)) <= 0.3)


def test_a_rows_command_does_not_depend_on_the_batch():
    ensemble = MeanPolicy.from_checkpoints(MEMBERS[:2])
    probe, others = _observations(1, seed=4), _observations(100, seed=5)
    alone = ensemble(probe)[0]
    for key, value in vars(probe).items():
        getattr(others, key)[[0, 37, 99]] = value[0]
    np.testing.assert_array_equal(ensemble(others)[[0, 37, 99]], np.tile(alone, (3, 1)))


def test_members_of_another_station_or_one_member_are_refused():
    with pytest.raises(ValueError, match="share their station"):
        MeanPolicy.from_checkpoints([MEMBERS[0], MODELS / "task1-mono"])
    with pytest.raises(ValueError, match="two networks or more"):
        MeanPolicy.from_checkpoints(MEMBERS[:1])


def test_model_names_several_folders_by_commas():
    assert member_paths("a,b/c") == [Path("a"), Path("b/c")]
    assert member_paths(MODELS / "task1-poly") == [MODELS / "task1-poly"]
    assert ensemble_digest(["ab", "cd"]) != ensemble_digest(["cd", "ab"])


def test_evaluate_drives_an_ensemble_and_names_it(tmp_path):
    from training.stages.config import EvaluateConfig
    from training.stages.evaluate import evaluate

    model = ",".join(str(p) for p in MEMBERS[:2])
    config = EvaluateConfig(runs=4, seed=3, demos=False, figures=False)
    metrics = evaluate(model, tmp_path / "eval", config, threads=1)
    assert metrics["checkpoint"] == model and len(metrics["network"]) == 12
    assert metrics["learned"]["runs"] == 4 and metrics["station"] == "poly"
