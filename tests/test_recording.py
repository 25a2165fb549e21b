"""Rerun recordings, read back with rerun's own reader and checked with `rerun rrd verify`."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rerun.chunk as rrc

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.recording import (
    entity_name,
    record_dataset,
    record_runs,
    representative_runs,
    scan_points,
)
from marxbot_mj.runner.generate import GenerateConfig, generate
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_parts


@pytest.fixture(scope="module")
def uniform_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("uniform")
    generate(GenerateConfig(runs=5), out, progress=False)
    return out


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    generate(
        GenerateConfig.for_demo("demo-various", episode=EpisodeConfig(station="poly")),
        out,
        progress=False,
    )
    return out


def chunks(path: Path, blueprint: bool = False) -> list[rrc.Chunk]:
    reader = rrc.RrdReader(path)
    store = reader.blueprints()[0] if blueprint else None
    return list(reader.stream(store=store))


def rows_per_entity(path: Path) -> tuple[dict[str, int], dict[str, int]]:
    """(temporal rows, static rows) per entity path of the recording in `path`."""
    temporal: dict[str, int] = defaultdict(int)
    static: dict[str, int] = defaultdict(int)
    for chunk in chunks(path):
        (static if chunk.is_static else temporal)[chunk.entity_path] += chunk.num_rows
    return dict(temporal), dict(static)


def column(path: Path, entity: str, name: str) -> list:
    """All values of one column of an entity's temporal chunks, in row order."""
    values = []
    for chunk in chunks(path):
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            if name in batch.schema.names:
                values += batch.column(name).to_pylist()
    return values


def rerun_cli() -> str:
    """The `rerun` executable beside this interpreter (the venv's)."""
    return str(Path(sys.executable).with_name("rerun"))


# --------------------------------------------------------------------------- geometry


def test_scan_points_are_in_the_robot_frame_and_skip_misses():
    distance = np.full((2, 180), C.SCAN_RANGE)
    colour = np.full((2, 180, 3), 128, dtype=np.uint8)
    distance[0, 90], colour[0, 90] = 1.0, (255, 0, 0)  # straight ahead, red
    distance[0, 0] = 0.5  # straight behind
    distance[0, 45] = 0.25  # angle -pi/2: to the right
    positions, colours, counts = scan_points(distance, colour)
    np.testing.assert_array_equal(counts, [3, 0])  # the second scan saw nothing
    expected = [[-0.5, 0.0], [0.0, -0.25], [1.0, 0.0]]  # in ray order 0, 45, 90
    np.testing.assert_allclose(positions[:, :2], expected, atol=1e-12)
    np.testing.assert_allclose(positions[:, 2], C.SCANNER_HEIGHT)
    np.testing.assert_array_equal(colours[2], [255, 0, 0])


def test_entity_names_are_safe_path_parts():
    assert entity_name("run_007") == "run_007"
    assert entity_name("logs/ckpt/best model.safetensors") == "logs_ckpt_best_model.safetensors"
    assert entity_name("///") == "run"


# --------------------------------------------------------------------------- record_runs


def test_record_runs_logs_every_step_of_every_run(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    runs, compare = [ds.run(1), ds.run(3)], [ds.run(3), ds.run(1)]  # different lengths on purpose
    path = record_runs(
        tmp_path / "two.rrd", runs, station="poly", labels=["a", "b"], compare=compare
    )
    temporal, static = rows_per_entity(path)
    for name, run, other in (("a", runs[0], compare[0]), ("b", runs[1], compare[1])):
        steps, other_steps = len(run["robot_pose"]), len(other["robot_pose"])
        assert steps != other_steps
        for entity in ("robot", "robot/scan/hits", "robot/scan/rays", "trajectory/run"):
            assert temporal[f"/world/{name}/{entity}"] == steps, entity
        assert temporal[f"/world/{name}/compare_robot"] == other_steps
        assert temporal[f"/world/{name}/trajectory/expert"] == other_steps
        for side in ("left", "right"):
            for kind in ("applied", "expert"):
                assert temporal[f"/plots/{name}/wheels/{side}/{kind}"] == steps
        for key in ("position_error", "heading_error"):
            assert temporal[f"/plots/{name}/{key}/run"] == steps
            assert temporal[f"/plots/{name}/{key}/expert"] == other_steps
        for entity in ("goal", "goal/outline", "robot/body", "robot/heading", "robot/range"):
            assert static[f"/world/{name}/{entity}"] >= 1, entity
            assert f"/world/{name}/{entity}" not in temporal, f"{entity} must be static"
    for part in station_parts("poly"):
        assert static[f"/world/station/{part.name}"] == 1
        assert f"/world/station/{part.name}" not in temporal


def test_recorded_values_are_the_run_data(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    run = ds.run(2)
    path = record_runs(tmp_path / "one.rrd", [run], station="poly", labels=["r"])
    steps = len(run["robot_pose"])
    translation = np.array(
        [v[0] for v in column(path, "/world/r/robot", "Transform3D:translation")]
    )
    np.testing.assert_allclose(translation[:, :2], run["robot_pose"][:, :2])
    quaternion = np.array([v[0] for v in column(path, "/world/r/robot", "Transform3D:quaternion")])
    yaw = 2 * np.arctan2(quaternion[:, 2], quaternion[:, 3])
    np.testing.assert_allclose(np.cos(yaw), np.cos(run["robot_pose"][:, 2]), atol=1e-6)
    # Timelines: step k at k * 0.1 s of sim_time (durations are stored in nanoseconds).
    assert column(path, "/world/r/robot", "step") == list(range(steps))
    sim_time = column(path, "/world/r/robot", "sim_time")
    assert sim_time[-1].total_seconds() == pytest.approx((steps - 1) * C.CONTROL_TIMESTEP)
    hits = column(path, "/world/r/robot/scan/hits", "Points3D:positions")
    expected = (run["scan_distance"] < C.SCAN_RANGE - 1e-6).sum(axis=1)
    np.testing.assert_array_equal([len(h or []) for h in hits], expected)
    error = [v[0] for v in column(path, "/plots/r/position_error/run", "Scalars:scalars")]
    np.testing.assert_allclose(error, run["position_error"], rtol=1e-6)


def test_station_boxes_carry_the_station_colours(tmp_path, demo_dir):
    run = Dataset.open(demo_dir).run(0)
    for station in ("mono", "poly"):
        path = record_runs(tmp_path / f"{station}.rrd", [run], station=station)
        found = {}
        for chunk in chunks(path):
            if chunk.entity_path.startswith("/world/station/"):
                packed = chunk.to_record_batch().column("Boxes3D:colors").to_pylist()[0][0]
                found[chunk.entity_path.rsplit("/", 1)[1]] = (
                    packed >> 24,
                    (packed >> 16) & 255,
                    (packed >> 8) & 255,
                )
        expected = {p.name: tuple(round(255 * v) for v in p.rgb) for p in station_parts(station)}
        assert found == expected


def test_blueprint_opens_on_a_top_view_beside_the_plots(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    path = record_runs(tmp_path / "bp.rrd", [ds.run(0), ds.run(1)], station="poly")
    eye, kinds = {}, defaultdict(int)
    for chunk in chunks(path, blueprint=True):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith("EyeControls3D:"):
                eye[name.split(":")[1]] = np.array(batch.column(name).to_pylist()[0][0])
            if name == "ViewBlueprint:class_identifier":
                kinds[batch.column(name).to_pylist()[0][0]] += 1
    # Straight down onto the floor, the screen's up along +y: x right, y up, not mirrored.
    np.testing.assert_allclose(eye["eye_up"], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(eye["position"][:2], eye["look_target"][:2])
    assert eye["position"][2] > eye["look_target"][2] + 1.0
    assert kinds == {"3D": 1, "TimeSeries": 6}  # three plots per run


def test_rerun_verifies_the_file(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    path = record_runs(
        tmp_path / "v.rrd", [ds.run(0)], station="poly", compare=[ds.run(0)], policy_label="learned"
    )
    result = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "verified without error" in result.stdout + result.stderr


def test_record_runs_rejects_inconsistent_input(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    run = ds.run(0)
    with pytest.raises(ValueError, match="labels"):
        record_runs(tmp_path / "x.rrd", [run, run], station="mono", labels=["a", "a"])
    with pytest.raises(ValueError, match="compare"):
        record_runs(tmp_path / "x.rrd", [run], station="mono", compare=[run, run])
    with pytest.raises(ValueError, match="lacks"):
        record_runs(tmp_path / "x.rrd", [{"robot_pose": run["robot_pose"]}], station="mono")
    with pytest.raises(ValueError, match="differ"):
        record_runs(tmp_path / "x.rrd", [run], station="mono", compare=[run], policy_label="expert")


# --------------------------------------------------------------------------- record_dataset


def test_representative_runs_pick_fastest_median_slowest_and_misses():
    steps = np.array([50, -1, 20, 90, -1, 60, -1])
    final = np.zeros((7, 3))
    final[[1, 4, 6], 0] = [0.5, 0.1, 2.0]  # misses end 0.5, 0.1 and 2.0 m from the goal
    ds = SimpleNamespace(
        runs={
            "reached": steps >= 0,
            "steps_to_goal": steps,
            "final_pose": final,
            "goal_pose": np.zeros((7, 3)),
        }
    )
    assert representative_runs(ds) == {
        2: "fastest",
        5: "median",
        3: "slowest",
        4: "nearest_miss",
        6: "farthest_miss",
    }
    ds.runs["reached"] = np.zeros(7, bool)
    assert set(representative_runs(ds, misses=1).values()) == {"nearest_miss"}


def test_record_dataset_writes_representative_runs(uniform_dir):
    ds = Dataset.open(uniform_dir)
    paths = record_dataset(uniform_dir)
    assert all(p.parent == uniform_dir / "recordings" for p in paths)
    fastest = int(np.argmin(np.where(ds.runs["reached"], ds.runs["steps_to_goal"], 10**6)))
    assert f"run_{fastest:03d}_fastest.rrd" in {p.name for p in paths}
    for path in paths:
        index = int(re.match(r"run_(\d+)", path.name).group(1))
        temporal, _ = rows_per_entity(path)
        assert temporal[f"/world/run_{index:03d}/robot"] == len(ds.run(index)["robot_pose"])
        assert temporal[f"/plots/run_{index:03d}/position_error/expert"] > 0  # config's policy


def test_record_dataset_puts_a_demo_set_into_one_file(demo_dir, tmp_path):
    ds = Dataset.open(demo_dir)
    (path,) = record_dataset(
        demo_dir, out_dir=tmp_path, compare_dir=demo_dir, labels=("learned", "expert")
    )
    assert path.name == "demo-various.rrd"
    temporal, _ = rows_per_entity(path)
    robots = sorted(e for e in temporal if re.fullmatch(r"/world/run_\d{3}/robot", e))
    assert robots == [f"/world/run_{i:03d}/robot" for i in range(ds.num_runs)]
    assert temporal["/world/run_004/trajectory/expert"] == len(ds.run(4)["robot_pose"])


def test_record_dataset_checks_its_arguments(uniform_dir, demo_dir, tmp_path):
    with pytest.raises(ValueError, match="runs"):
        record_dataset(uniform_dir, compare_dir=demo_dir, out_dir=tmp_path)
    with pytest.raises(ValueError, match="not in"):
        record_dataset(uniform_dir, runs=[99], out_dir=tmp_path)
    (path,) = record_dataset(uniform_dir, runs=[1], out_dir=tmp_path)
    assert path.name == "run_001.rrd"


def test_only_the_recording_package_imports_rerun_and_it_imports_no_matplotlib():
    package = Path(__file__).resolve().parents[1] / "marxbot_mj"

    def importers(name: str) -> list[str]:
        pattern = rf"^\s*(import {name}|from {name})"
        return sorted(
            str(p.relative_to(package))
            for p in package.rglob("*.py")
            if re.search(pattern, p.read_text(), re.MULTILINE)
        )

    assert importers("rerun") == [
        "recording/__init__.py",
        "recording/layout.py",
        "recording/log.py",
    ]
    assert not [p for p in importers("matplotlib") if p.startswith("recording")]


def test_names_from_a_dataset_never_leave_the_output_folder(tmp_path):
    """A crafted `initial_poses` attribute must not make a path outside the recordings."""
    from marxbot_mj.data.dataset import RUN_KEYS
    from marxbot_mj.data.writer import DatasetWriter

    source = tmp_path / "source"
    generate(GenerateConfig.for_demo("demo-circle"), source, progress=False)
    ds = Dataset.open(source)
    crafted = {**ds.config, "initial_poses": "demo/../../../escaped"}  # a well-formed dataset
    writer = DatasetWriter(tmp_path / "crafted", {**ds.attrs, "config": crafted})
    runs = {key: ds.runs[key] for key in RUN_KEYS}
    writer.append(ds.steps(), {**runs, "length": np.diff(ds.episode_ends, prepend=0)})
    writer.finish({})
    paths = record_dataset(tmp_path / "crafted", out_dir=tmp_path / "recordings")
    assert [p.parent for p in paths] == [tmp_path / "recordings"]
    assert not list(tmp_path.glob("escaped*")) and not list(tmp_path.parent.glob("escaped*"))
    assert entity_name("..") == "run" and entity_name("../x") == "x"
