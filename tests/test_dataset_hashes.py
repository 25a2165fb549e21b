"""Datasets stay bit-identical across restructurings: the arrays of a few small datasets (both
tasks, both stations, both experts, wheel noise, a demo set, a non-expert policy) are hashed and
compared with the hashes recorded before the episode was given one definition."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from numpy._core._multiarray_umath import __cpu_features__

from marxbot_mj.data.dataset import RUN_KEYS, STEP_KEYS, Dataset
from marxbot_mj.episode.rules import EpisodeConfig as Episode
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate

RECORD = json.loads((Path(__file__).parent / "data" / "dataset_hashes.json").read_text())
OLD = "clearance"  # the default expert when the hashes were recorded
NEAR = {"colour_range": 1.5}  # and the scanner, which saw no colour beyond its range
CONFIGS = {
    "t1_mono_clearance": GenerateConfig(Episode(expert=OLD, **NEAR), runs=60, seed=0),
    "t1_poly_paper_noise": GenerateConfig(
        Episode(station="poly", expert="paper", wheel_noise=0.02, **NEAR), runs=40, seed=5
    ),
    "t2_poly": GenerateConfig(Episode(task="ring_goal", station="poly", expert=OLD, **NEAR), 40, 2),
    "t2_mono_noise": GenerateConfig(
        Episode(task="ring_goal", station="mono", wheel_noise=0.05, expert=OLD, **NEAR),
        runs=30,
        seed=7,
    ),
    "demo_circle": GenerateConfig.for_demo(
        "demo-circle", episode=Episode(station="poly", expert=OLD, **NEAR)
    ),
    "t1_policy": GenerateConfig(Episode(station="poly", expert=OLD, **NEAR), runs=30, seed=1),
}


class ScanPolicy:
    """Wheel speeds from the nearest hit: a policy of the scan alone."""

    def reset(self, n: int) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        d = obs.scan_distance.min(axis=1)
        return np.stack([0.1 + 0.05 * np.tanh(d), 0.1 - 0.05 * np.tanh(d - 0.5)], 1)


def _digests(path: Path) -> dict[str, str]:
    ds = Dataset.open(path)
    out = {}
    for prefix, keys in (("data", STEP_KEYS), ("meta", RUN_KEYS)):
        for key in keys:
            a = np.ascontiguousarray(ds.group[f"{prefix}/{key}"][:])
            text = str((a.dtype.str, a.shape)).encode() + a.tobytes()
            out[f"{prefix}/{key}"] = hashlib.sha256(text).hexdigest()[:16]
    out["meta/episode_ends"] = hashlib.sha256(ds.episode_ends.tobytes()).hexdigest()[:16]
    return out


def _same_environment() -> bool:
    env = RECORD["environment"]
    features = sorted(k for k, v in __cpu_features__.items() if v)
    return (env["numpy"], env["mujoco"], env["cpu_features"]) == (
        np.__version__,
        mujoco.__version__,
        features,
    )


@pytest.mark.skipif(
    not _same_environment(),
    reason="float results depend on the numpy/MuJoCo builds and the CPU: hashes not comparable",
)
@pytest.mark.parametrize("name", list(CONFIGS))
def test_datasets_are_bit_identical_to_the_recorded_ones(name, tmp_path):
    policy = ScanPolicy() if name == "t1_policy" else None
    generate(
        CONFIGS[name],
        tmp_path,
        policy=policy,
        policy_name="spin" if policy else "expert",
        progress=False,
    )
    assert _digests(tmp_path) == RECORD["hashes"][name]
