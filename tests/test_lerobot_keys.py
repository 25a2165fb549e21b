"""The LeRobot export's policy-input keys, `observation.environment_state` and
`observation.state`, checked against the named keys they are made of, the source dataset, their
statistics, and the way LeRobot's policies select their inputs from `info.json`.

LeRobot (`lerobot/utils/constants.py`): OBS_STATE = "observation.state", OBS_ENV_STATE =
"observation.environment_state", OBS_IMAGES = "observation.images"; `dataset_to_policy_features`
(`lerobot/datasets/utils.py`) types a feature VISUAL by dtype image / video, ENV if its key is
OBS_ENV_STATE, STATE if it starts with "observation", ACTION if with "action"; ACT's and Diffusion
Policy's `validate_features` want an image or the environment state, and their robot state is
the STATE feature named OBS_STATE (`PreTrainedConfig.robot_state_feature`)."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.data.export import ExportConfig, export
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate

ENV = "observation.environment_state"
STATE = "observation.state"


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """Task 2 (a goal per run) with wheel noise: the applied command differs from the label;
    runs cut at 50 steps, so some end moving (a stopped run ends on a zero command, which would
    hide a previous episode's command leaking into the next one's first frame)."""
    out = tmp_path_factory.mktemp("source") / "ds"
    episode = EpisodeConfig(
        task="ring_goal", station="poly", wheel_noise=0.02, scan_noise=0.01, max_steps=50
    )
    generate(GenerateConfig(episode, runs=6, seed=7), out, threads=1, progress=False)
    return out


@pytest.fixture(scope="module")
def exported(source, tmp_path_factory) -> tuple[Path, dict, dict[str, np.ndarray]]:
    """(folder, info.json, every data column as numpy of its feature's shape)."""
    out = tmp_path_factory.mktemp("lerobot") / "export"
    # A small file size: several data files, so the columns are read across files.
    export(source, out, ExportConfig(format="lerobot", data_file_size_mb=0.05))
    info = json.loads((out / "meta/info.json").read_text())
    files = sorted((out / "data").glob("chunk-*/file-*.parquet"))
    assert len(files) > 1
    table = pa.concat_tables([pq.read_table(f) for f in files])
    data = {}
    for name, feature in info["features"].items():
        array = table.column(name).combine_chunks()
        while pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
            array = array.flatten()
        values = array.to_numpy(zero_copy_only=False)
        data[name] = values.reshape(-1, *feature["shape"]) if feature["shape"] != [1] else values
    return out, info, data


def test_the_policy_keys_have_their_shapes_dtypes_and_names(exported):
    out, info, data = exported
    features = info["features"]
    frames = info["total_frames"]
    assert features[ENV]["dtype"] == "float32" and features[ENV]["shape"] == [720]
    assert features[STATE]["dtype"] == "float32" and features[STATE]["shape"] == [5]
    for key in (ENV, STATE):
        assert data[key].dtype == np.float32 and data[key].shape == (
            frames,
            *features[key]["shape"],
        )
        names = features[key]["names"]
        assert len(names) == features[key]["shape"][0] and len(set(names)) == len(names)
    assert features[STATE]["names"] == [
        "goal_x",
        "goal_y",
        "goal_yaw",
        "last_left_wheel",
        "last_right_wheel",
    ]
    names = features[ENV]["names"]
    assert names[0] == "distance_000" and names[179] == "distance_179"
    assert names[180:183] == ["red_000", "green_000", "blue_000"] and names[-1] == "blue_179"
    # Vectors are fixed-size lists, as LeRobot's loader casts a 1-D feature (datasets.Sequence).
    schema = pq.read_schema(next((out / "data").glob("chunk-*/file-*.parquet")))
    assert schema.field(ENV).type == pa.list_(pa.float32(), 720)
    assert schema.field(STATE).type == pa.list_(pa.float32(), 5)
    # The named keys are still there.
    for key in ("observation.scan_distance", "observation.scan_colour", "observation.goal"):
        assert key in features


def test_environment_state_is_the_named_scan_keys_in_one_vector(exported):
    _, _, data = exported
    frames = len(data["index"])
    colours = data["observation.scan_colour"].reshape(frames, 540).astype(np.float32) / 255
    want = np.concatenate([data["observation.scan_distance"], colours], axis=1)
    assert np.array_equal(data[ENV], want)
    assert np.array_equal(data[ENV][:, :180], data["observation.scan_distance"])
    rgb = data[ENV][:, 180:].reshape(frames, 180, 3)
    assert np.array_equal(np.rint(rgb * 255).astype(np.uint8), data["observation.scan_colour"])
    assert data[ENV][:, 180:].min() >= 0 and data[ENV][:, 180:].max() <= 1
    assert data[ENV][:, 180:].max() > 0.5  # the colours are there, not all black


def test_state_is_the_goal_and_the_previous_applied_command(source, exported):
    _, _, data = exported
    ds = Dataset.open(source)
    episode = data["episode_index"]
    assert sorted(set(episode.tolist())) == list(range(ds.num_runs))
    differ = False
    for e in range(ds.num_runs):
        run = ds.run(e)
        rows = data[STATE][episode == e]
        assert np.array_equal(rows[:, :3], run["goal_pose"].astype(np.float32))
        assert np.array_equal(rows[0, 3:], [0, 0])  # nothing applied before the first step
        assert np.array_equal(rows[1:, 3:], run["applied_command"][:-1])
        # The applied command, not the action column (the expert's clamped label, default).
        differ |= not np.array_equal(rows[1:, 3:], run["expert_command_clamped"][:-1])
    assert differ
    # Some episode after the first follows one that ended moving: the zeros above are no accident.
    ends = [ds.run(e)["applied_command"][-1] for e in range(ds.num_runs - 1)]
    assert any(np.any(end != 0) for end in ends)
    # Task 2: the goal changes from run to run.
    assert len({tuple(g) for g in data[STATE][:, :3].tolist()}) == ds.num_runs


def test_policy_key_statistics_match_numpy(exported):
    out, info, data = exported
    stats = json.loads((out / "meta/stats.json").read_text())
    episodes = pa.concat_tables(
        [pq.read_table(f) for f in sorted((out / "meta/episodes").glob("chunk-*/file-*.parquet"))]
    ).to_pydict()
    # Every other feature's statistics hold these keys; so must the new ones.
    keys = set(stats["observation.scan_distance"])
    assert {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= keys
    for key in (ENV, STATE):
        assert set(stats[key]) == keys, key
        x = data[key].astype(np.float64)
        got = {k: np.array(v) for k, v in stats[key].items()}
        assert got["count"].tolist() == [len(x)]
        assert np.array_equal(got["min"], x.min(0)) and np.array_equal(got["max"], x.max(0))
        assert np.allclose(got["mean"], x.mean(0), rtol=1e-12, atol=1e-12), key
        assert np.allclose(got["std"], x.std(0), rtol=1e-9, atol=1e-12), key
        for q in (1, 10, 50, 90, 99):
            assert np.allclose(got[f"q{q:02d}"], np.quantile(x, q / 100, axis=0)), (key, q)
        for e in range(info["total_episodes"]):
            rows = x[data["episode_index"] == e]
            assert np.array_equal(episodes[f"stats/{key}/min"][e], rows.min(0)), key
            assert np.array_equal(episodes[f"stats/{key}/max"][e], rows.max(0)), key
            assert np.allclose(episodes[f"stats/{key}/mean"][e], rows.mean(0), atol=1e-12), key
            assert np.allclose(episodes[f"stats/{key}/std"][e], rows.std(0), atol=1e-9), key
            assert episodes[f"stats/{key}/count"][e] == [len(rows)]


def policy_inputs(features: dict[str, dict]) -> dict[str, str]:
    """LeRobot's `dataset_to_policy_features` less the shapes: the type of each input."""
    types = {}
    for key, feature in features.items():
        if feature["dtype"] in ("image", "video"):
            types[key] = "VISUAL"
        elif key == ENV:
            types[key] = "ENV"
        elif key.startswith("observation"):
            types[key] = "STATE"
    return types


def act_inputs(features: dict[str, dict]) -> list[str]:
    """The inputs ACT and Diffusion Policy read: robot state, environment state, images."""
    types = policy_inputs(features)
    chosen = [k for k, t in types.items() if t == "STATE" and k == STATE]
    chosen += [k for k, t in types.items() if t == "ENV"]
    chosen += [k for k, t in types.items() if t == "VISUAL" and k.startswith("observation.images")]
    # validate_features: at least one image or the environment state.
    if not any(types[k] in ("VISUAL", "ENV") for k in chosen):
        raise ValueError("You must provide at least one image or the environment state")
    return chosen


def test_act_style_input_selection_finds_both_keys(exported):
    _, info, _ = exported
    assert act_inputs(info["features"]) == [STATE, ENV]
    # Without the two keys (the export before them), ACT refuses the dataset.
    named = {k: v for k, v in info["features"].items() if k not in (STATE, ENV)}
    with pytest.raises(ValueError, match="environment state"):
        act_inputs(named)
    # The privileged pose is no policy input.
    assert "privileged.robot_pose" not in policy_inputs(info["features"])


def _doctor() -> list[str] | None:
    if shutil.which("lerobot-doctor"):
        return ["lerobot-doctor"]
    if importlib.util.find_spec("lerobot_doctor") is not None:
        import sys

        return [sys.executable, "-m", "lerobot_doctor.cli"]
    return None


@pytest.mark.skipif(_doctor() is None, reason="lerobot-doctor is not installed")
def test_lerobot_doctor_finds_no_format_errors(exported):
    out, _, _ = exported
    done = subprocess.run(
        [*_doctor(), "check", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    report = json.loads(done.stdout)
    assert report["codebase_version"] == "v3.0"
    checks = {c["name"]: c for c in report["checks"]}
    assert report["summary"]["FAIL"] == 0, [c for c in report["checks"] if c["severity"] == "FAIL"]
    for name in ("Metadata & Format Compliance", "Temporal Consistency", "Feature Consistency"):
        assert checks[name]["severity"] == "PASS", checks[name]
    readiness = [m["message"] for m in checks["Training Readiness"]["messages"]]
    assert "State observation features found" in readiness
