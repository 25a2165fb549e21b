"""Dataset generation: determinism, layout, splits, resume after an interruption, bad input."""

import json

import numpy as np
import pytest
import zarr

from marxbot_mj.data.dataset import RUN_KEYS, STEP_KEYS, Dataset, DatasetError
from marxbot_mj.data.output import OutputError
from marxbot_mj.episode.rules import EpisodeConfig, expert_config
from marxbot_mj.episode.runs import DEMO_POSES, draw_runs
from marxbot_mj.runner.generate import GenerateConfig, generate
from marxbot_mj.world import constants as C
from marxbot_mj.world.constants import NEAR_GOAL_START_HEADING as NEAR_GOAL_HEADING
from marxbot_mj.world.constants import NEAR_GOAL_START_RADIUS as NEAR_GOAL_RADIUS
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import station_distance

RUNS = 24


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "one_thread"
    summary = generate(GenerateConfig(runs=RUNS, seed=3), out, threads=1, slots=7, progress=False)
    return out, summary


def test_same_seed_gives_identical_dataset_whatever_threads_and_slots(small, tmp_path):
    out, _ = small
    other = tmp_path / "two_threads"
    generate(GenerateConfig(runs=RUNS, seed=3), other, threads=2, slots=RUNS, progress=False)
    a, b = Dataset.open(out), Dataset.open(other)
    for key in STEP_KEYS:
        assert np.array_equal(a.steps(keys=[key])[key], b.steps(keys=[key])[key]), key
    for key in RUN_KEYS:
        assert np.array_equal(a.runs[key], b.runs[key]), key
    assert a.identity == b.identity


def test_another_seed_gives_other_runs(small, tmp_path):
    out, _ = small
    initial_a, _ = draw_runs("fixed_goal", "uniform", 3, RUNS)
    initial_b, _ = draw_runs("fixed_goal", "uniform", 4, RUNS)
    assert not np.allclose(initial_a, initial_b)
    assert np.allclose(Dataset.open(out).runs["initial_pose"], initial_a)


def test_layout_is_readable_with_plain_zarr(small):
    out, summary = small
    group = zarr.open_group(out / "dataset.zarr", mode="r")
    ends = group["meta/episode_ends"][:]
    assert len(ends) == RUNS and ends[-1] == summary["samples"]
    assert group["data/scan_distance"].shape == (ends[-1], 180)
    assert group["data/scan_colour"].shape == (ends[-1], 180, 3)
    assert group["data/scan_colour"].dtype == np.uint8
    assert group.attrs["config"]["runs"] == RUNS
    assert len(group.attrs["model_hash"]) == 64
    assert set(group.attrs["versions"]) >= {"mujoco", "dm-control", "numpy"}
    assert group.attrs["complete"] is True


def test_steps_are_consistent_with_runs(small):
    out, _ = small
    ds = Dataset.open(out)
    for i in range(ds.num_runs):
        run = ds.run(i)
        assert np.allclose(run["robot_pose"][0], ds.runs["initial_pose"][i], atol=1e-6)
        assert np.allclose(run["goal_pose"], C.FIXED_GOAL)
        if ds.runs["reached"][i]:
            k = ds.runs["steps_to_goal"][i]
            assert run["goal_reached"][k] and not run["goal_reached"][:k].any()
            assert len(run["robot_pose"]) == k + C.STEPS_AFTER_GOAL + 1
        else:
            assert len(run["robot_pose"]) == C.EPISODE_STEPS
        assert np.all(np.abs(run["applied_command"]) <= C.MAX_WHEEL_SPEED + 1e-6)
        assert np.array_equal(run["applied_command"], run["expert_command_clamped"])
        assert np.all((run["scan_distance"] > 0) & (run["scan_distance"] <= C.SCAN_RANGE))


def test_summary_file(small):
    out, summary = small
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    assert on_disk["runs"] == RUNS
    assert 0.9 <= on_disk["reached_fraction"] <= 1.0
    assert on_disk["steps_to_goal"]["median"] > 10
    assert sum(on_disk["samples_per_split"].values()) == on_disk["samples"]


def test_splits_are_exact_counts_by_run(small):
    out, _ = small
    ds = Dataset.open(out)
    counts = np.bincount(ds.runs["split"], minlength=3)
    assert counts.tolist() == [17, 4, 3]  # round(0.7 * 24), round(0.15 * 24), rest
    train = ds.steps("train", ["robot_pose"])["robot_pose"]
    lengths = np.diff(np.concatenate([[0], ds.episode_ends]))
    assert len(train) == lengths[ds.runs["split"] == 0].sum()


@pytest.mark.parametrize("threads", [1, 2])
def test_interrupted_generation_keeps_complete_runs_and_resumes(
    tmp_path, small, monkeypatch, threads
):
    out, _ = small
    partial = tmp_path / "partial"
    import marxbot_mj.runner.generate as gen

    monkeypatch.setattr(gen, "MIN_BLOCK_RUNS", 5)
    original = gen.BatchRunner.run

    def interrupted(self, *args, **kwargs):
        for count, item in enumerate(original(self, *args, **kwargs)):
            if count == 12:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(gen.BatchRunner, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate(
            GenerateConfig(runs=RUNS, seed=3), partial, threads=threads, slots=7, progress=False
        )
    ds = Dataset.open(partial)
    assert 5 <= ds.num_runs < RUNS and not ds.complete
    reference = Dataset.open(out)
    n = ds.num_runs
    assert np.array_equal(
        ds.steps()["scan_distance"], reference.steps()["scan_distance"][: ds.num_steps]
    )
    assert np.array_equal(ds.runs["initial_pose"], reference.runs["initial_pose"][:n])

    monkeypatch.setattr(gen.BatchRunner, "run", original)
    generate(GenerateConfig(runs=RUNS, seed=3), partial, threads=threads, slots=7, progress=False)
    resumed = Dataset.open(partial)
    assert resumed.complete and resumed.num_runs == RUNS
    for key in STEP_KEYS:
        assert np.array_equal(resumed.steps(keys=[key])[key], reference.steps(keys=[key])[key])


def test_a_crash_inside_a_block_commit_keeps_the_committed_runs_and_resumes(
    tmp_path, small, monkeypatch
):
    """zarr's append writes an array's new shape before its chunks: a crash between the two
    leaves episode ends that read 0. The commit record still says what was committed."""
    out = tmp_path / "torn"
    import marxbot_mj.runner.generate as gen

    monkeypatch.setattr(gen, "MIN_BLOCK_RUNS", 5)
    original = zarr.Array.append
    appends = []

    def torn(self, data, axis=0):
        if self.path == "meta/episode_ends":
            appends.append(len(data))
            if len(appends) == 2:  # the second block: its shape lands, its rows do not
                self.resize((self.shape[0] + len(data),))
                raise OSError("killed mid-commit")
        return original(self, data, axis)

    monkeypatch.setattr(zarr.Array, "append", torn)
    with pytest.raises((OSError, DatasetError)):
        generate(GenerateConfig(runs=RUNS, seed=3), out, threads=1, slots=7, progress=False)
    monkeypatch.setattr(zarr.Array, "append", original)
    ends = zarr.open_group(out / "dataset.zarr", mode="r")["meta/episode_ends"]
    assert ends.shape[0] == appends[0] + appends[1] and ends[-1] == 0  # the torn rows
    partial = Dataset.open(out, verify=True)
    assert partial.num_runs == appends[0] and not partial.complete
    reference = Dataset.open(small[0])
    assert np.array_equal(partial.episode_ends, reference.episode_ends[: appends[0]])

    generate(GenerateConfig(runs=RUNS, seed=3), out, threads=1, slots=7, progress=False)
    resumed = Dataset.open(out, verify=True)
    assert resumed.complete and resumed.num_runs == RUNS
    for key in STEP_KEYS:
        assert np.array_equal(resumed.steps(keys=[key])[key], reference.steps(keys=[key])[key])
    for key in RUN_KEYS:
        assert np.array_equal(resumed.runs[key], reference.runs[key]), key


def test_demo_poses_are_the_reference_ones():
    initial, goals = draw_runs("fixed_goal", "demo-circle", 0, 10)
    rel = initial[:, :2] - goals[:, :2]
    assert np.allclose(np.hypot(*rel.T), 2.0)
    bearings = np.arctan2(rel[:, 1], rel[:, 0])
    expected = np.array([b for _, b, _ in DEMO_POSES["demo-circle"]])
    assert np.allclose(np.cos(bearings - expected), 1.0)
    various, _ = draw_runs("fixed_goal", "demo-various", 0, 7)
    # the station's centre, moved out until the robot clears the back wall by 1 cm
    assert np.allclose(various[0], [0.025, 0.0, 0.0], atol=1e-12)


def test_uniform_starts_clear_the_station_and_lie_in_the_disc():
    initial, goals = draw_runs("fixed_goal", "uniform", 5, 400)
    assert np.all(np.hypot(*(initial[:, :2] - goals[:, :2]).T) <= C.INITIAL_RADIUS)
    assert np.all(station_distance(initial[:, :2]) >= C.ROBOT_RADIUS + C.STATION_CLEARANCE)


@pytest.mark.parametrize("task", ["fixed_goal", "ring_goal"])
def test_near_goal_starts_lie_round_each_goal_heading_its_way(task):
    initial, goals = draw_runs(task, "near-goal", 5, 400)
    offset = np.hypot(*(initial[:, :2] - goals[:, :2]).T)
    assert offset.max() <= NEAR_GOAL_RADIUS and np.median(offset) > NEAR_GOAL_RADIUS / 2
    turn = np.abs(wrap_angle(initial[:, 2] - goals[:, 2]))
    assert turn.max() <= NEAR_GOAL_HEADING and turn.max() > 0.9 * NEAR_GOAL_HEADING
    assert np.all(station_distance(initial[:, :2]) >= C.ROBOT_RADIUS + C.STATION_CLEARANCE)
    assert len(np.unique(goals, axis=0)) == (1 if task == "fixed_goal" else 400)


def test_ring_goal_runs_draw_goals_in_the_ring():
    _, goals = draw_runs("ring_goal", "uniform", 2, 200)
    radius = np.hypot(goals[:, 0], goals[:, 1])
    assert np.all((radius >= C.RING_GOAL_RADII[0]) & (radius <= C.RING_GOAL_RADII[1]))
    assert expert_config("clearance", "ring_goal").reverse_gear is False


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"runs": 0}, "runs must be a positive integer"),
        ({"runs": -3}, "runs must be a positive integer"),
        ({"initial_poses": "demo-circle", "runs": 3}, "pass --runs 10"),
        ({"seed": -1}, "seed must be a non-negative integer"),
    ],
)
def test_bad_config_is_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GenerateConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"station": "rainbow"}, "unknown station 'rainbow'"),
        ({"task": "dance"}, "unknown task 'dance'"),
    ],
)
def test_bad_episode_is_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GenerateConfig(EpisodeConfig(**kwargs))


def test_refuses_a_folder_holding_something_else(tmp_path):
    (tmp_path / "notes.txt").write_text("precious")
    (tmp_path / "summary.json").write_text("{}")  # ours, but notes.txt is not
    for overwrite in (False, True):
        with pytest.raises(OutputError, match=r"did not write \(notes.txt, summary.json\)"):
            generate(GenerateConfig(runs=2), tmp_path, overwrite=overwrite, progress=False)
    assert (tmp_path / "notes.txt").read_text() == "precious"


def test_overwrite_refuses_to_delete_a_zarr_store_that_is_not_ours(tmp_path):
    foreign = zarr.open_group(tmp_path / "dataset.zarr", mode="w")
    foreign.create_array("images", shape=(4,), dtype="uint8")[:] = 7
    with pytest.raises(OutputError, match=r"did not write \(dataset.zarr\)"):
        generate(GenerateConfig(runs=2), tmp_path, overwrite=True, progress=False)
    images = zarr.open_group(tmp_path / "dataset.zarr", mode="r")["images"][:]
    assert images.tolist() == [7, 7, 7, 7]


def test_refuses_to_overwrite_another_config_without_overwrite(small, tmp_path):
    out = tmp_path / "ds"
    generate(GenerateConfig(runs=2, seed=1), out, progress=False)
    with pytest.raises(DatasetError, match="--overwrite"):
        generate(GenerateConfig(runs=2, seed=2), out, progress=False)
    assert Dataset.open(out).config["seed"] == 1
    generate(GenerateConfig(runs=2, seed=2), out, overwrite=True, progress=False)
    assert Dataset.open(out).config["seed"] == 2


def test_a_folder_made_with_other_expert_gains_is_not_resumed_into(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    generate(GenerateConfig(runs=2, seed=1), out, progress=False)
    made = Dataset.open(out).attrs["expert_parameters"]
    assert made == GenerateConfig().episode.expert_parameters()
    other = {**made, "k1": made["k1"] + 1.0}  # the same expert's name, another release's gains
    monkeypatch.setattr(EpisodeConfig, "expert_parameters", lambda self: other)
    with pytest.raises(DatasetError, match=r"another expert's parameters \(k1 "):
        generate(GenerateConfig(runs=2, seed=1), out, progress=False)  # as if to resume it
    assert Dataset.open(out).num_runs == 2 and Dataset.open(out).attrs["expert_parameters"] == made


def test_opening_something_that_is_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        Dataset.open(tmp_path)
    zarr.open_group(tmp_path / "dataset.zarr", mode="w")
    with pytest.raises(DatasetError, match="not a marxbot-mj dataset"):
        Dataset.open(tmp_path)


@pytest.mark.parametrize("version", [1, 2])  # 2: the last format without a commit record
def test_a_dataset_of_an_older_format_is_refused_with_the_fix(tmp_path, version):
    out = tmp_path / "old"
    generate(GenerateConfig(runs=2, seed=2), out, progress=False)
    zarr.open_group(out / "dataset.zarr", mode="r+").attrs["version"] = version
    with pytest.raises(DatasetError, match=rf"version {version} dataset.*generate it again"):
        Dataset.open(out)
    with pytest.raises(DatasetError, match=f"version {version}"):  # resuming would mix formats
        generate(GenerateConfig(runs=2, seed=2), out, progress=False)
    generate(GenerateConfig(runs=2, seed=2), out, overwrite=True, progress=False)
    assert Dataset.open(out).complete


@pytest.mark.parametrize(("runs", "what"), [(3 * 10**8, "memory"), (10**14, "memory")])
def test_a_run_count_the_machine_cannot_hold_is_refused_up_front(tmp_path, runs, what):
    with pytest.raises(ValueError, match=f"runs need about .* GiB of {what}.*fewer runs"):
        generate(GenerateConfig(runs=runs), tmp_path / "huge", progress=False)
    assert not (tmp_path / "huge").exists()


def test_a_dataset_larger_than_the_free_disk_is_refused_up_front(tmp_path, monkeypatch):
    import shutil

    import marxbot_mj.runner.generate as gen

    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(1, 1, 10**6))
    with pytest.raises(ValueError, match="GiB free: free some space or ask for fewer runs"):
        gen.generate(GenerateConfig(runs=1000), tmp_path / "big", progress=False)
    assert not (tmp_path / "big").exists()


def test_runs_finished_behind_an_unfinished_one_are_kept_across_an_interrupt(
    tmp_path, small, monkeypatch
):
    """Run 0 is slow: 12 later runs finish first, and Ctrl-C comes. Nothing can be committed
    in run order, so the 12 are saved and the next run takes them back, simulating the rest."""
    out, _ = small
    import marxbot_mj.runner.generate as gen

    original = gen.BatchRunner.run

    def run_0_last(self, *args, **kwargs):
        held = []
        for count, item in enumerate(original(self, *args, **kwargs)):
            if item[0] == 0:
                held.append(item)
                continue
            if count == 12:
                raise KeyboardInterrupt
            yield item
        yield from held

    monkeypatch.setattr(gen.BatchRunner, "run", run_0_last)
    partial = tmp_path / "partial"
    with pytest.raises(KeyboardInterrupt):
        generate(GenerateConfig(runs=RUNS, seed=3), partial, threads=1, slots=7, progress=False)
    assert Dataset.open(partial).num_runs == 0
    saved = sorted(p.name for p in (partial / "pending").iterdir())
    assert len(saved) >= 10 and "run_000000000.npz" not in saved

    simulated = []
    monkeypatch.setattr(
        gen.BatchRunner,
        "run",
        lambda self, initial, *a, run_ids=None, **k: (
            simulated.extend(run_ids) or original(self, initial, *a, run_ids=run_ids, **k)
        ),
    )
    generate(GenerateConfig(runs=RUNS, seed=3), partial, threads=1, slots=7, progress=False)
    assert 0 in simulated and not set(simulated) & {int(n[4:13]) for n in saved}
    assert not (partial / "pending").exists()
    reference, resumed = Dataset.open(out), Dataset.open(partial)
    for key in STEP_KEYS:
        assert np.array_equal(resumed.steps(keys=[key])[key], reference.steps(keys=[key])[key])
    for key in RUN_KEYS:
        assert np.array_equal(resumed.runs[key], reference.runs[key]), key


@pytest.mark.parametrize(
    ("task", "goal", "message"),
    [
        ("ring_goal", (0.0, 0.15, 0.0), r"inside the station: a robot there would overlap it"),
        ("ring_goal", (1.5, 0.0, 0.0), r"1.500 m from the station's centre, outside Task 2's ring"),
        ("ring_goal", (0.8, np.nan, 0.0), r"a goal is a finite \(x, y, yaw\)"),
        ("fixed_goal", (0.8, 0.0, 0.0), r"the fixed_goal task's goal is fixed"),
    ],
)
def test_a_goal_outside_the_ring_or_inside_the_station_is_refused(task, goal, message):
    with pytest.raises(ValueError, match=message):
        GenerateConfig(EpisodeConfig(task=task), runs=2, goal=goal)


def test_every_run_aims_at_a_goal_of_ones_choice(tmp_path):
    goal = (0.0, -0.8, 1.0)
    generate(GenerateConfig(EpisodeConfig(task="ring_goal"), runs=3, goal=goal), tmp_path,
             progress=False)  # fmt: skip
    ds = Dataset.open(tmp_path)
    np.testing.assert_array_equal(ds.runs["goal_pose"], np.tile(goal, (3, 1)))
    assert ds.config["goal"] == list(goal)
