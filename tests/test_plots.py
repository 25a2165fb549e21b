"""Figures from dataset folders: survivor-bias-free bands, files that exist and are real PNGs."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marxbot_mj.data.dataset import RUN_KEYS, STEP_KEYS
from marxbot_mj.data.writer import DatasetWriter
from marxbot_mj.episode.rules import EpisodeConfig, expert_config
from marxbot_mj.expert.law import Expert
from marxbot_mj.plots import (
    QUANTILES,
    error_bands,
    hold_final,
    plot_comparison,
    plot_dataset,
)
from marxbot_mj.runner.generate import GenerateConfig, generate
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import BOXES, station_parts

DATASET_FIGURES = {
    "initial_final_positions.png",
    "position_heatmap.png",
    "time_to_goal.png",
    "errors_over_time.png",
    "position_over_time.png",
}
COMPARISON_FIGURES = {
    "compare_trajectories.png",
    "compare_final_positions.png",
    "compare_errors_over_time.png",
    "compare_time_to_goal.png",
    "compare_tolerances.png",
    "compare_heatmaps.png",
}


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; fails on anything that is not a PNG."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_figures(paths: list[Path], names: set[str]) -> None:
    assert {p.name for p in paths} == names
    for path in paths:
        assert path.is_file(), path
        width, height = png_size(path)
        assert 600 <= width <= 4000 and 400 <= height <= 4000, (path.name, width, height)
        assert path.stat().st_size > 20_000, f"{path.name} looks empty"


class SloppyExpert:
    """A stand-in for a learned controller: the expert with a steering bias and noise."""

    def __init__(self) -> None:
        self.expert = Expert(expert_config("clearance", "fixed_goal"))
        self.rng = np.random.default_rng(0)

    def reset(self, n_runs: int) -> None:
        self.expert.reset(n_runs)
        self.rng = np.random.default_rng(0)

    def reset_slots(self, slots: np.ndarray) -> None:
        if hasattr(self.expert, "reset_slots"):  # the expert keeps per-run gear state
            self.expert.reset_slots(slots)

    def __call__(self, obs) -> np.ndarray:
        _, clamped = self.expert(obs.robot_pose, obs.goal_pose, obs.active)
        return clamped + np.array([-0.01, 0.01]) + self.rng.normal(0.0, 0.01, clamped.shape)


@pytest.fixture(scope="module")
def uniform_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("uniform")
    generate(GenerateConfig(runs=8), out, progress=False)
    return out


@pytest.fixture(scope="module")
def demo_dirs(tmp_path_factory) -> tuple[Path, Path]:
    """The demo-various starts driven by the expert and by the sloppy stand-in."""
    expert, learned = tmp_path_factory.mktemp("demo_expert"), tmp_path_factory.mktemp("demo_sloppy")
    config = GenerateConfig.for_demo("demo-various", episode=EpisodeConfig(station="poly"))
    generate(config, expert, progress=False)
    generate(config, learned, progress=False, policy=SloppyExpert())
    return expert, learned


def write_synthetic(
    path: Path, lengths: list[int], reached: list[bool], shift: float = 0.0
) -> Path:
    """A dataset of straight-line runs towards the fixed goal, with the given lengths; runs that
    do not reach stop half-way. `shift` (m) moves every start along x."""
    goal = np.array(C.FIXED_GOAL)
    steps: dict[str, list[np.ndarray]] = {k: [] for k in STEP_KEYS}
    runs: dict[str, list] = {k: [] for k in RUN_KEYS}
    for i, (length, hit) in enumerate(zip(lengths, reached, strict=True)):
        start = goal + np.array([1.0 + 0.1 * i + shift, 0.5, 0.0])
        fraction = np.linspace(0.0, 1.0 if hit else 0.5, length)[:, None]
        pose = start + fraction * (goal - start)
        error = np.linalg.norm(pose[:, :2] - goal[:2], axis=1)
        columns = {
            "scan_distance": np.full((length, 180), C.SCAN_RANGE),
            "scan_colour": np.full((length, 180, 3), 128, dtype=np.uint8),
            "robot_pose": pose,
            "goal_pose": np.tile(goal, (length, 1)),
            "expert_command": np.full((length, 2), 0.1),
            "expert_command_clamped": np.full((length, 2), 0.1),
            "applied_command": np.full((length, 2), 0.1),
            "position_error": error,
            "heading_error": np.zeros(length),
            "goal_reached": error < C.GOAL_POSITION_TOLERANCE,
            "station_contact": np.zeros(length, bool),
        }
        for key, (_, dtype, _) in STEP_KEYS.items():
            steps[key].append(np.asarray(columns[key], dtype=dtype))
        for key, value in (
            ("seed", i),
            ("initial_pose", start),
            ("final_pose", pose[-1]),
            ("goal_pose", goal),
            ("reached", hit),
            ("steps_to_goal", length - 1 if hit else -1),
            ("split", 0),
        ):
            runs[key].append(value)
    writer = DatasetWriter(path, {"config": {"station": "mono", "initial_poses": "uniform"}})
    writer.append(
        {k: np.concatenate(v) for k, v in steps.items()},
        {"length": np.array(lengths), **{k: np.array(v) for k, v in runs.items()}},
    )
    writer.finish({})
    return path


# --------------------------------------------------------------------------- statistics


def test_hold_final_pads_every_run_with_its_last_value():
    held = hold_final([np.array([3.0, 2.0, 1.0]), np.array([5.0]), np.arange(5.0)])
    np.testing.assert_array_equal(held, [[3, 2, 1, 1, 1], [5, 5, 5, 5, 5], [0, 1, 2, 3, 4]])


def test_error_bands_have_no_survivor_bias():
    # Nine runs finish at step 2 with error 1; one slow run stays at 10 for 20 steps. A per-step
    # statistic over the runs still going would report a median of 10 after step 2, and padding
    # with zeros a median of 0; holding the final value gives 1.
    fast = [np.array([10.0, 5.0, 1.0])] * 9
    slow = [np.full(20, 10.0)]
    bands = error_bands(fast + slow)
    assert bands.shape == (len(QUANTILES), 20)
    median = bands[QUANTILES.index(0.5)]
    np.testing.assert_array_equal(median[2:], 1.0)
    np.testing.assert_array_equal(median[:2], [10.0, 5.0])
    # 90 % quantile of nine 1s and one 10, linear interpolation: 1 + 0.1 * 9
    np.testing.assert_allclose(bands[QUANTILES.index(0.9), 2:], 1.9)
    np.testing.assert_array_equal(bands[QUANTILES.index(0.1)], np.r_[10.0, 5.0, np.ones(18)])
    assert np.all(np.diff(bands, axis=0) >= 0), "quantile rows must be ordered"


def test_error_bands_extend_to_a_shared_length():
    bands = error_bands([np.array([2.0, 1.0])], length=6)
    np.testing.assert_array_equal(bands[2], [2, 1, 1, 1, 1, 1])
    with pytest.raises(ValueError, match="shorter"):
        error_bands([np.arange(5.0)], length=3)
    with pytest.raises(ValueError):
        hold_final([])


def test_station_colours_come_from_the_mjcf():
    poly = {p.label: p.rgb for p in station_parts("poly")}
    assert poly == {
        "arm +y": (0.839, 0.153, 0.157),
        "arm -y": (0.173, 0.627, 0.173),
        "back wall": (1.0, 0.895, 0.201),
    }
    assert {p.rgb for p in station_parts("mono")} == {(0.0, 0.5, 0.5)}
    assert [p.box for p in station_parts("mono")] == [tuple(b) for b in BOXES]
    with pytest.raises(ValueError, match="station"):
        station_parts("stripes")


def test_a_scaled_station_is_drawn_at_its_size():
    from matplotlib.figure import Figure

    from marxbot_mj.plots.draw import draw_station

    drawn = {}
    for size in (1.0, 1.1):
        ax = Figure().add_subplot()
        draw_station(ax, "poly", size=size)
        drawn[size] = [(p.get_x(), p.get_width()) for p in ax.patches]
    reference = [(b[0], b[1] - b[0]) for b in BOXES]
    assert np.allclose(drawn[1.0], reference)
    assert np.allclose(drawn[1.1], [(1.1 * x, 1.1 * w) for x, w in reference])


# --------------------------------------------------------------------------- figures


def test_plot_dataset_writes_the_figures_into_the_dataset(uniform_dir):
    paths = plot_dataset(uniform_dir)
    assert all(p.parent == uniform_dir / "figures" for p in paths)
    assert_figures(paths, DATASET_FIGURES)  # uniform starts: no demo trajectories


def test_plot_dataset_of_a_demo_set_adds_the_trajectories(demo_dirs, tmp_path):
    paths = plot_dataset(demo_dirs[0], tmp_path / "figs")
    assert_figures(paths, DATASET_FIGURES | {"demo_trajectories.png"})


def test_plot_dataset_copes_with_runs_that_never_reach(tmp_path):
    folder = write_synthetic(tmp_path / "ds", lengths=[30, 200, 200], reached=[False] * 3)
    assert_figures(plot_dataset(folder), DATASET_FIGURES)


def test_plot_comparison_writes_side_by_side_figures(demo_dirs, tmp_path):
    expert, learned = demo_dirs
    paths = plot_comparison(expert, learned, tmp_path / "cmp", labels=("expert", "sloppy"))
    assert_figures(paths, COMPARISON_FIGURES)


def test_plot_comparison_refuses_different_run_sets(demo_dirs, uniform_dir, tmp_path):
    with pytest.raises(ValueError, match="runs"):
        plot_comparison(demo_dirs[0], uniform_dir, tmp_path)
    base = write_synthetic(tmp_path / "a", lengths=[20, 20], reached=[True, True])
    moved = write_synthetic(tmp_path / "c", lengths=[20, 20], reached=[True, True], shift=0.2)
    with pytest.raises(ValueError, match="different poses"):
        plot_comparison(base, moved, tmp_path / "bad")
    assert not (tmp_path / "bad").exists(), "nothing is drawn before the check"


def test_plots_import_neither_torch_nor_mujoco_nor_pyplot():
    code = (
        "import sys, marxbot_mj.plots; "
        "bad = {'torch', 'mujoco', 'matplotlib.pyplot'} & set(sys.modules); "
        "print(','.join(sorted(bad))); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, f"plots imported {result.stdout.strip()} {result.stderr}"


def test_synthetic_dataset_helper_is_what_the_tests_assume(tmp_path):
    from marxbot_mj.data.dataset import Dataset

    ds = Dataset.open(write_synthetic(tmp_path / "ds", lengths=[5, 9], reached=[True, False]))
    np.testing.assert_array_equal(np.diff(ds.episode_ends, prepend=0), [5, 9])
    assert ds.run(0)["position_error"][-1] == pytest.approx(0.0, abs=1e-9)
    assert ds.run(1)["position_error"][-1] > 0.5
    assert math.isclose(ds.runs["initial_pose"][1, 0], C.FIXED_GOAL[0] + 1.1)


def _goal_stars(ax) -> list:
    return [line for line in ax.get_lines() if line.get_marker() == "*"]


def test_trajectories_mark_each_runs_own_goal_in_task_2(tmp_path, uniform_dir):
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.plots.draw import new_figure, run_colour
    from marxbot_mj.plots.panels import plot_trajectories

    config = GenerateConfig(runs=3, episode=EpisodeConfig(task="ring_goal", max_steps=5))
    generate(config, tmp_path / "ring", progress=False)
    ring = Dataset.open(tmp_path / "ring")
    goals = ring.runs["goal_pose"]
    assert len(np.unique(goals, axis=0)) == 3
    ax = new_figure(6, 6).add_subplot()
    plot_trajectories(ax, ring, [0, 1, 2], ranges=False)
    stars = _goal_stars(ax)
    assert [tuple(s.get_xydata()[0]) for s in stars] == [tuple(g[:2]) for g in goals]
    assert [s.get_color() for s in stars] == [run_colour(k, 3) for k in range(3)]

    fixed = Dataset.open(uniform_dir)  # Task 1: one goal, one star
    ax = new_figure(6, 6).add_subplot()
    plot_trajectories(ax, fixed, [0, 1, 2], ranges=False)
    assert len(_goal_stars(ax)) == 1
