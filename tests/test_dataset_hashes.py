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

PINNED = Path(__file__).parent / "data" / "dataset_hashes.json"
RECORD = json.loads(PINNED.read_text())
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
    # Today's defaults and Task 2's labeller, pinned on 2026-12-25 (before any speed-up of them)
    "t1_poly_smooth": GenerateConfig(Episode(station="poly"), runs=30, seed=3),
    "t2_poly_replanning": GenerateConfig(
        Episode(task="ring_goal", station="poly", expert="replanning"), runs=20, seed=3
    ),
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


def _environment() -> dict:
    features = sorted(k for k, v in __cpu_features__.items() if v)
    return {"numpy": np.__version__, "mujoco": mujoco.__version__, "cpu_features": features}


def _recorded_hashes() -> dict | None:
    """The hashes pinned on a machine like this one (same builds and CPU features), if any."""
    here = _environment()
    for record in RECORD["records"]:
        if record["environment"] == here:
            return record["hashes"]
    return None


def _generate(name: str, out: Path) -> dict[str, str]:
    policy = ScanPolicy() if name == "t1_policy" else None
    policy_name = "spin" if policy else "expert"
    generate(CONFIGS[name], out, policy=policy, policy_name=policy_name, progress=False)
    return _digests(out)


@pytest.mark.skipif(
    _recorded_hashes() is None,
    reason="float results depend on the numpy/MuJoCo builds and the CPU: no hashes pinned for "
    "this machine (python tests/test_dataset_hashes.py --pin)",
)
@pytest.mark.parametrize("name", list(CONFIGS))
def test_datasets_are_bit_identical_to_the_recorded_ones(name, tmp_path):
    if name not in _recorded_hashes():
        pytest.skip(f"{name} was pinned on other machines only (python {__file__} --pin)")
    assert _generate(name, tmp_path) == _recorded_hashes()[name]


def pin() -> None:
    """Record this machine's hashes beside the others' (replacing its own): run it on a commit
    whose datasets are known to be right, e.g. one that `tools/fingerprint.py` showed equal to
    the commit before a change."""
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        hashes = {name: _generate(name, Path(folder) / name) for name in CONFIGS}
    here = _environment()
    mine = _recorded_hashes() or {}
    changed = sorted(k for k in mine if mine[k] != hashes.get(k))
    if changed:  # pinning is for configs new here, or a machine new here, not for a change
        sys.exit(f"refused: {changed} differ from the hashes pinned here; see tools/fingerprint.py")
    records = [r for r in RECORD["records"] if r["environment"] != here]
    RECORD["records"] = [*records, {"environment": here, "hashes": hashes}]
    PINNED.write_text(json.dumps(RECORD, indent=1) + "\n")
    print(f"pinned {len(hashes)} datasets' hashes for this machine in {PINNED}")


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--pin"]:
        sys.exit("usage: python tests/test_dataset_hashes.py --pin")
    pin()
