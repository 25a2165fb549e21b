"""The batched runner and its MuJoCo backend: scans, lanes and their threads, failures and
early stops."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.mujoco_backend import MujocoBatchBackend, lane_layout
from marxbot_mj.world import constants as C
from marxbot_mj.world.scene import build_model, build_static_model
from marxbot_mj.world.stations import station_distance


def _random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < n:
        x, y = rng.uniform(-1.8, 2.0), rng.uniform(-1.8, 1.8)
        if station_distance(np.array([x, y])) > C.ROBOT_RADIUS + 0.01:
            poses.append((x, y, rng.uniform(-np.pi, np.pi)))
    return np.array(poses)


CAVITY_AND_FAR = [(0.08, 0.0, 0.3), (0.05, 0.01, 3.0), (2.1, 0.0, 0.0), (-1.9, 0.3, 2.0)]


@pytest.mark.parametrize("nthread", [1, 2])
def test_batched_scans_equal_the_task_scans(physics, station, nthread):
    """The backend scans many robots at once, the dm_env task one: the same scanner, so the same
    scans to the bit, whatever the thread count."""
    poses = np.vstack([_random_poses(146, seed=11), CAVITY_AND_FAR])
    n = len(poses)
    backend = MujocoBatchBackend(
        build_model(station, rangefinders=False), build_static_model(station), n, nthread
    )
    slots = np.arange(n)
    backend.reset(slots, poses)
    distance, colour = backend.scan(slots, backend.poses(n))
    hits = 0
    for i, pose in enumerate(poses):
        physics.set_robot_pose(*pose)
        want_distance, want_colour = physics.scan()
        np.testing.assert_array_equal(distance[i], want_distance)
        np.testing.assert_array_equal(colour[i], want_colour)
        hits += int((want_distance < C.SCAN_RANGE).sum())
    assert hits > 1000  # the poses really do see the station


def test_the_static_scene_is_the_scene_without_the_robot():
    full, static = build_model("poly"), build_static_model("poly")
    robot = full.body(C.ROBOT_BODY).id
    names = {full.geom(i).name for i in range(full.ngeom)}
    of_robot = {
        full.geom(i).name
        for i in range(full.ngeom)
        if full.body_rootid[full.geom_bodyid[i]] == robot
    }
    assert of_robot and {static.geom(i).name for i in range(static.ngeom)} == names - of_robot
    for name in C.STATION_GEOMS:  # the same boxes in the same places
        np.testing.assert_array_equal(static.geom(name).size, full.geom(name).size)
    assert static.nq == 0 and static.nu == 0 and static.nsensor == 0


@pytest.mark.parametrize(
    ("capacity", "threads", "layout"),
    [
        (500, 2, [(250, 1), (250, 1)]),
        (7, 2, [(4, 1), (3, 1)]),
        (500, 1, [(500, 1)]),
        (1, 2, [(1, 2)]),
        (100, 5, [(50, 3), (50, 2)]),
    ],
)
def test_lane_layout_splits_slots_and_threads(capacity, threads, layout):
    assert lane_layout(capacity, threads) == layout


def _runs(n: int):
    initial, goals = draw_runs("fixed_goal", "uniform", 5, n)
    return initial, goals


class FailingPolicy:
    """Fails on its third call, in whichever lane gets there first."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, n_runs: int) -> None:
        self.n = n_runs

    def __call__(self, obs) -> np.ndarray:
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("policy failed on purpose")
        return np.zeros((self.n, 2))


def _lane_threads() -> int:
    return sum(1 for t in threading.enumerate() if t.daemon and t.name.startswith("Thread"))


def test_a_failure_in_a_lane_is_raised_to_the_caller_and_stops_the_other():
    runner = BatchRunner(EpisodeConfig(), 8, threads=2)
    assert len(runner.lanes) == 2
    before = _lane_threads()
    with pytest.raises(RuntimeError, match="policy failed on purpose"):
        list(runner.run(*_runs(16), policy=FailingPolicy()))
    assert _lane_threads() == before


def test_closing_the_run_early_stops_the_lanes():
    runner = BatchRunner(EpisodeConfig(), 8, threads=2)
    before = _lane_threads()
    runs = runner.run(*_runs(40))
    first = next(runs)
    assert first[2]["length"] >= 1
    runs.close()
    assert _lane_threads() == before


def test_two_lanes_give_the_runs_of_one(tmp_path):
    initial, goals = _runs(12)
    results = {}
    for threads in (1, 2):
        runner = BatchRunner(EpisodeConfig(), 5, threads=threads)
        assert len(runner.lanes) == threads
        results[threads] = {
            run: (steps, result) for run, steps, result in runner.run(initial, goals)
        }
    assert sorted(results[1]) == sorted(results[2]) == list(range(12))
    for run, (steps, result) in results[1].items():
        other_steps, other_result = results[2][run]
        assert result["length"] == other_result["length"]
        for key, value in steps.items():
            np.testing.assert_array_equal(value, other_steps[key], err_msg=f"run {run} {key}")


def test_generation_benchmark_reports_its_figures(capsys):
    from marxbot_mj.bench import bench_generate

    result = bench_generate(runs=12, threads=2, repeat=2)
    assert result["samples"] > 12 and result["threads"] == 2
    assert len(result["ratios"]) == 2
    assert result["ratio_to_bare_physics"] in result["ratios"]
    assert 0.05 < result["ratio_to_bare_physics"] < 2.0  # both sides really ran
    assert result["control_steps_per_s"] > 0 and result["bare_physics_control_steps_per_s"] > 0
    assert "ratio" in capsys.readouterr().out
    with pytest.raises(ValueError, match="repeat"):
        bench_generate(runs=12, repeat=0)


@pytest.mark.parametrize(
    ("pose", "message"),
    [
        ((0.0, 0.0, 0.0), r"overlaps the station: the robot's rim would be 15.0 mm inside it"),
        ((0.03, 0.15, 1.0), r"overlaps the station"),  # in the arm
        ((5.0, 0.0, 0.0), r"off the floor"),
        ((np.nan, 0.0, 0.0), r"must be finite"),
    ],
)
def test_poses_in_the_station_or_off_the_floor_are_refused(physics, pose, message):
    with pytest.raises(ValueError, match=message):
        physics.set_robot_pose(*pose)
    runner = BatchRunner(EpisodeConfig(), 2, threads=1)
    initial, goals = _runs(2)
    initial[1] = pose
    with pytest.raises(ValueError, match="initial pose .*" + message.split(":")[0]):
        list(runner.run(initial, goals))
    with pytest.raises(ValueError, match=message.split(":")[0]):
        runner.reset(initial, goals, runs=[0, 1])


def test_a_pose_touching_the_station_is_accepted(physics):
    physics.set_robot_pose(-0.07 + C.ROBOT_RADIUS + 1e-4, 0.0, 0.0)  # 0.1 mm clear of the wall
