"""Scale-out on Ray: shards of runs on a local two-CPU cluster make the single-machine dataset, bit
for bit; a partial dataset resumes after its committed shards; without Ray, --ray says what to
install. One cluster for the module (starting one takes ~8 s)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from marxbot_cli.main import main
from marxbot_mj.data.dataset import Dataset
from marxbot_mj.data.writer import DatasetWriter
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import dataset_attrs, generate, simulate_range
from marxbot_mj.runner.scale import ScaleError, _checked, generate_on_ray, import_ray, parse_address

CONFIG = GenerateConfig(
    EpisodeConfig(task="ring_goal", station="poly", wheel_noise=0.02, scan_noise=0.01),
    runs=12,
    seed=3,
)


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def single_machine(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "ds"
    generate(CONFIG, out, threads=1, progress=False)
    return out


def assert_same_dataset(a: Path, b: Path) -> None:
    """Every array, in the same order and dtype, and the attributes but the closing summary."""
    x, y = Dataset.open(a), Dataset.open(b)
    assert np.array_equal(x.episode_ends, y.episode_ends)
    for key, values in x.steps().items():
        other = y.steps(keys=[key])[key]
        assert values.dtype == other.dtype and np.array_equal(values, other), key
    for key, values in x.runs.items():
        assert values.dtype == y.runs[key].dtype and np.array_equal(values, y.runs[key]), key
    strip = {"summary"}
    assert {k: v for k, v in x.attrs.items() if k not in strip} == {
        k: v for k, v in y.attrs.items() if k not in strip
    }
    assert x.complete and y.complete


def test_a_range_of_runs_simulated_apart_is_those_rows_of_the_dataset(single_machine):
    ds = Dataset.open(single_machine)
    steps, runs, _ = simulate_range(CONFIG, 5, 9, threads=1)
    first, last = ds.run_bounds(5)[0], ds.run_bounds(8)[1]
    for key, values in ds.steps().items():
        assert np.array_equal(values[first:last], steps[key]), key
    assert runs["length"].tolist() == np.diff(ds.episode_ends)[4:8].tolist()
    for key, values in ds.runs.items():
        assert np.array_equal(values[5:9], runs[key]), key
    with pytest.raises(ValueError, match="not within the 12 runs"):
        simulate_range(CONFIG, 10, 13)


def test_shards_on_two_workers_make_the_single_machine_dataset(
    ray_cluster, single_machine, tmp_path
):
    out = tmp_path / "ray"
    summary = generate_on_ray(CONFIG, out, shard_runs=5, progress=False)  # 5 + 5 + 2 runs
    assert summary["ray"]["shards"] == 3 and summary["ray"]["resumed_after_runs"] == 0
    assert summary["runs"] == 12
    assert_same_dataset(single_machine, out)


def test_a_partial_dataset_resumes_after_its_committed_shards(
    ray_cluster, single_machine, tmp_path
):
    out = tmp_path / "partial"
    steps, runs, model = simulate_range(CONFIG, 0, 4, threads=1)
    writer = DatasetWriter(out, dataset_attrs(CONFIG, model))
    writer.append(steps, runs)  # one shard committed, then the driver died ...
    writer.close()  # ... and its lock with it
    summary = generate_on_ray(CONFIG, out, shard_runs=4, progress=False)
    assert summary["ray"]["resumed_after_runs"] == 4
    assert summary["ray"]["shards"] == 2  # runs 4-7 and 8-11 only
    assert_same_dataset(single_machine, out)
    # Run again: nothing left, nothing redone.
    again = generate_on_ray(CONFIG, out, shard_runs=4, progress=False)
    assert again["ray"]["shards"] == 0
    assert_same_dataset(single_machine, out)


def test_tasks_no_node_can_run_are_refused(ray_cluster, tmp_path):
    with pytest.raises(ScaleError, match="asks for 3 CPUs and the largest node .* has 2"):
        generate_on_ray(CONFIG, tmp_path / "d", threads=3, progress=False)


def test_command_line_generate_on_ray(ray_cluster, single_machine, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["generate", "--task", "ring_goal", "--station", "poly", "--wheel-noise", "0.02"]
    argv += ["--scan-noise", "0.01", "--runs", "12", "--seed", "3", "--out", str(out)]
    assert main([*argv, "--no-figures", "--ray", "local:2"]) == 0
    assert "12 runs" in capsys.readouterr().out
    assert_same_dataset(single_machine, out)


def test_a_node_with_other_physics_or_a_failed_task_is_refused():
    class Ray:  # what _checked needs of ray
        class exceptions:
            RayError = RuntimeError

        @staticmethod
        def get(ref):
            return {"model_hash": "0" * 64, "versions": {"mujoco": "0.0"}, "node": "far-away"}

    attrs = {"model_hash": "f" * 64, "versions": {"mujoco": "4.0.1"}}
    with pytest.raises(ScaleError, match="node far-away simulates with other physics"):
        _checked(Ray, None, attrs, 0)

    class Failing(Ray):
        @staticmethod
        def get(ref):
            raise RuntimeError("ModuleNotFoundError: No module named 'marxbot_mj'")

    with pytest.raises(ScaleError, match="runs from 40 failed: .*No module named .*installed"):
        _checked(Failing, None, attrs, 40)


def test_without_ray_the_error_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ScaleError, match=r"pip install 'marxbot-mj\[ray\]'"):
        import_ray()
    argv = ["generate", "--runs", "3", "--out", str(tmp_path / "d"), "--ray", "local"]
    assert main(argv) == 2
    assert "Ray, which is not installed" in capsys.readouterr().err


def test_addresses():
    assert parse_address("local") == (None, None)
    assert parse_address("local:2") == (None, 2)
    assert parse_address("auto") == ("auto", None)
    assert parse_address("ray://head:10001") == ("ray://head:10001", None)
    with pytest.raises(ScaleError, match="local:N"):
        parse_address("local:two")


@pytest.mark.slow
def test_experiment_on_ray_reports_what_the_sequential_run_does(ray_cluster, tmp_path):
    import torch

    from training.stages.experiment import run_experiment
    from training.stages.presets import PRESETS
    from training.stages.ray_experiment import run_experiment_on_ray

    preset = replace(
        PRESETS["quickstart"], data_runs=10, eval_runs=3, max_epochs=2, patience=2, demos=False
    )
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the Ray tasks' count (threads=1): the same numbers
    try:
        sequential = run_experiment(
            preset, tmp_path / "seq", data_root=tmp_path / "data", threads=1, command="cmd"
        )
    finally:
        torch.set_num_threads(threads)
    parallel = run_experiment_on_ray(
        preset, tmp_path / "ray", address=None, data_root=tmp_path / "data-ray", threads=1,
        command="cmd",
    )  # fmt: skip

    def comparable(report: Path) -> list[str]:
        """The report without what differs between any two runs: the date and wall times,
        and the folder names of the two runs."""
        text = report.read_text().replace("data-ray", "data").replace(str(report.parent), "OUT")
        lines, skip = [], False
        for line in text.splitlines():
            if line.startswith("## "):
                skip = line == "## Wall times (s)"
            if not skip and not line.startswith("Command:"):
                lines.append(line)
        return lines

    assert comparable(parallel) == comparable(sequential)
    assert "| baseline |" in parallel.read_text()
