"""Exports to LeRobot v3.0 and robomimic, read back with pyarrow, pandas and h5py only and compared
value for value with the source dataset (every column, every episode)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import zarr

from marxbot_cli.main import main
from marxbot_mj.data.dataset import SPLITS, Dataset
from marxbot_mj.data.export import ExportConfig, ExportError, export
from marxbot_mj.episode.rules import EpisodeConfig, goal_observation, reward
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from marxbot_mj.world.geometry import pose_errors

DATA_COLUMNS = (
    "observation.scan_distance",
    "observation.scan_colour",
    "observation.goal",
    "observation.environment_state",
    "observation.state",
    "privileged.robot_pose",
    "action",
    "next.reward",
    "next.done",
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """Task 2 with wheel noise, so the applied command differs from the expert's label."""
    out = tmp_path_factory.mktemp("source") / "ds"
    episode = EpisodeConfig(task="ring_goal", station="poly", wheel_noise=0.02, scan_noise=0.01)
    generate(GenerateConfig(episode, runs=14, seed=4), out, threads=1, progress=False)
    return out


def expected(ds: Dataset, runs, action_key: str = "expert_command_clamped") -> dict:
    """What every exported column holds, built run by run from the source."""
    parts: dict[str, list] = {k: [] for k in DATA_COLUMNS}
    index = 0
    for e, i in enumerate(runs):
        r = ds.run(i)
        n = len(r["robot_pose"])
        after = np.concatenate([r["robot_pose"][1:], ds.runs["final_pose"][i][None]])
        position, heading = pose_errors(after, r["goal_pose"])
        # "after the step" is the next step's recorded error, as the dataset stored it.
        assert np.array_equal(position[:-1].astype(np.float32), r["position_error"][1:])
        done = np.zeros(n, bool)
        done[-1] = True
        values = {
            "observation.scan_distance": r["scan_distance"],
            "observation.scan_colour": r["scan_colour"],
            "observation.goal": goal_observation(r["goal_pose"]),
            "observation.environment_state": np.concatenate(
                [r["scan_distance"], r["scan_colour"].reshape(n, -1).astype(np.float32) / 255], 1
            ),
            "observation.state": np.concatenate(
                [r["goal_pose"], np.concatenate([[[0, 0]], r["applied_command"][:-1]])], 1
            ).astype(np.float32),
            "privileged.robot_pose": r["robot_pose"],
            "action": r[action_key],
            "next.reward": reward(position, heading).astype(np.float32),
            "next.done": done,
            "timestamp": (np.arange(n) / 10).astype(np.float32),
            "frame_index": np.arange(n),
            "episode_index": np.full(n, e),
            "index": index + np.arange(n),
            "task_index": np.zeros(n, np.int64),
        }
        index += n
        for k, v in values.items():
            parts[k].append(v)
    return {k: np.concatenate(v) for k, v in parts.items()}


def _numpy(column: pa.ChunkedArray, shape: list[int]) -> np.ndarray:
    array = column.combine_chunks()
    while pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
        array = array.flatten()
    values = array.to_numpy(zero_copy_only=False)
    return values.reshape(-1, *shape) if shape != [1] else values


def _files(root: Path, folder: str) -> list[Path]:
    files = sorted((root / folder).glob("chunk-*/file-*.parquet"))
    assert files, f"no parquet files under {folder}"
    return files


def test_lerobot_export_holds_every_value(source, tmp_path):
    out = tmp_path / "lerobot"
    # A tiny file size makes several data and episodes files, as a large dataset would.
    summary = export(source, out, ExportConfig(format="lerobot", data_file_size_mb=0.02))
    ds = Dataset.open(source)
    want = expected(ds, range(ds.num_runs))
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["robot_type"] == "marxbot" and info["total_tasks"] == 1
    assert info["total_episodes"] == summary["episodes"] == ds.num_runs == 14
    assert info["total_frames"] == ds.num_steps == len(want["index"])
    assert info["chunks_size"] == 1000 and info["splits"] == {"train": "0:14"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == (
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    assert list(info["features"]) == list(DATA_COLUMNS)

    data_files = _files(out, "data")
    assert len(data_files) > 2  # rolled over at the size limit
    tables = [pq.read_table(f) for f in data_files]
    table = pa.concat_tables(tables)
    assert table.column_names == list(DATA_COLUMNS)
    for name, feature in info["features"].items():
        values = _numpy(table.column(name), feature["shape"])
        assert values.dtype == np.dtype(feature["dtype"]), name
        assert values.shape == want[name].shape, name
        assert np.array_equal(values, want[name]), name
        names = feature["names"]
        assert names is None or len(names) == feature["shape"][0] or len(feature["shape"]) > 1
    assert info["features"]["observation.scan_colour"]["shape"] == [180, 3]
    # Scalars are plain columns, vectors fixed-size lists, the colours list<list> (datasets'
    # Array2D storage): the types LeRobot's loader casts to.
    assert table.schema.field("next.reward").type == pa.float32()
    assert table.schema.field("observation.goal").type == pa.list_(pa.float32(), 4)
    assert table.schema.field("observation.scan_colour").type == pa.list_(pa.list_(pa.uint8()))

    episodes = pa.concat_tables([pq.read_table(f) for f in _files(out, "meta/episodes")])
    assert len(_files(out, "meta/episodes")) > 1
    ep = episodes.to_pydict()
    lengths = np.diff(np.concatenate([[0], ds.episode_ends]))
    assert ep["episode_index"] == list(range(14))
    assert ep["length"] == lengths.tolist()
    assert ep["dataset_to_index"] == ds.episode_ends.tolist()
    assert ep["dataset_from_index"] == (ds.episode_ends - lengths).tolist()
    task = "drive the robot to the goal pose in the ring around the station (polychrome station)"
    assert ep["tasks"] == [[task]] * 14
    for e in range(14):  # each episode is in the data file its row names, all of it
        path = out / info["data_path"].format(
            chunk_index=ep["data/chunk_index"][e], file_index=ep["data/file_index"][e]
        )
        rows = pq.read_table(path).column("episode_index").to_numpy()
        assert (rows == e).sum() == lengths[e]
        meta = pq.read_table(
            out
            / "meta/episodes/chunk-{:03d}/file-{:03d}.parquet".format(
                ep["meta/episodes/chunk_index"][e], ep["meta/episodes/file_index"][e]
            )
        )
        assert e in meta.column("episode_index").to_pylist()
    assert ep["marxbot/run"] == list(range(14))
    assert ep["marxbot/split"] == [SPLITS[c] for c in ds.runs["split"]]
    for key in ("seed", "reached", "steps_to_goal", "initial_pose", "goal_pose", "final_pose"):
        assert np.array_equal(np.array(ep[f"marxbot/{key}"]), ds.runs[key]), key

    # Statistics, against numpy: per episode (meta/episodes) and overall (stats.json).
    stats = json.loads((out / "meta/stats.json").read_text())
    starts = ds.episode_ends - lengths
    for name, feature in info["features"].items():
        x = want[name].astype(np.float64).reshape(len(want[name]), *feature["shape"])
        overall = {k: np.array(v) for k, v in stats[name].items()}
        assert overall["count"].tolist() == [len(x)]
        assert np.array_equal(overall["min"], x.min(0)) and np.array_equal(overall["max"], x.max(0))
        assert np.allclose(overall["mean"], x.mean(0), rtol=1e-12, atol=1e-12)
        assert np.allclose(overall["std"], x.std(0), rtol=1e-9, atol=1e-12)
        for q in (1, 10, 50, 90, 99):
            assert np.allclose(overall[f"q{q:02d}"], np.quantile(x, q / 100, axis=0)), (name, q)
        for e in (0, 5, 13):
            rows = x[starts[e] : ds.episode_ends[e]]
            got = {k: np.array(ep[f"stats/{name}/{k}"][e]) for k in ("min", "max", "mean", "std")}
            assert np.array_equal(got["min"], rows.min(0)), name
            assert np.array_equal(got["max"], rows.max(0)), name
            assert np.allclose(got["mean"], rows.mean(0), rtol=1e-12, atol=1e-12), name
            assert np.allclose(got["std"], rows.std(0), rtol=1e-6, atol=1e-9), name
            assert ep[f"stats/{name}/count"][e] == [lengths[e]]

    tasks = pd.read_parquet(out / "meta/tasks.parquet")
    assert tasks.index.name == "task" and tasks.index.tolist() == [task]
    assert tasks["task_index"].tolist() == [0]
    provenance = json.loads((out / "meta/marxbot.json").read_text())
    assert (
        provenance["identity"] == ds.identity and provenance["action"] == "expert_command_clamped"
    )


def test_lerobot_export_of_one_split_with_the_applied_command(source, tmp_path):
    out = tmp_path / "validation"
    export(source, out, ExportConfig(format="lerobot", split="validation", action="applied"))
    ds = Dataset.open(source)
    runs = np.flatnonzero(ds.runs["split"] == 1)
    want = expected(ds, runs, "applied_command")
    assert not np.array_equal(want["action"], expected(ds, runs)["action"])  # noise applied
    table = pq.read_table(_files(out, "data")[0])
    info = json.loads((out / "meta/info.json").read_text())
    for name, feature in info["features"].items():
        assert np.array_equal(_numpy(table.column(name), feature["shape"]), want[name]), name
    episodes = pq.read_table(_files(out, "meta/episodes")[0]).to_pydict()
    assert episodes["marxbot/run"] == runs.tolist()
    assert episodes["episode_index"] == list(range(len(runs)))
    assert set(episodes["marxbot/split"]) == {"validation"}
    assert info["total_episodes"] == len(runs)


def test_robomimic_export_holds_every_value(source, tmp_path):
    out = tmp_path / "demos.hdf5"
    export(source, out, ExportConfig(format="robomimic"))
    ds = Dataset.open(source)
    with h5py.File(out, "r") as f:
        data = f["data"]
        assert data.attrs["total"] == ds.num_steps
        env = json.loads(data.attrs["env_args"])
        assert env["env_name"] == "ring_goal" and env["type"] == 2
        assert env["env_kwargs"]["station"] == "poly" and env["env_kwargs"]["wheel_noise"] == 0.02
        assert sorted(data, key=lambda k: int(k[5:])) == [f"demo_{i}" for i in range(14)]
        for i in range(ds.num_runs):
            want = expected(ds, [i])
            demo = data[f"demo_{i}"]
            n = len(want["index"])
            assert demo.attrs["num_samples"] == n
            assert demo.attrs["split"] == SPLITS[ds.runs["split"][i]]
            assert np.array_equal(demo["obs/scan_distance"][:], want["observation.scan_distance"])
            assert np.array_equal(demo["obs/scan_colour"][:], want["observation.scan_colour"])
            assert demo["obs/scan_colour"].dtype == np.uint8
            assert np.array_equal(demo["obs/goal"][:], want["observation.goal"])
            for key in ("scan_distance", "scan_colour", "goal"):
                now, later = demo[f"obs/{key}"][:], demo[f"next_obs/{key}"][:]
                assert np.array_equal(later[:-1], now[1:]) and np.array_equal(later[-1], now[-1])
            assert np.array_equal(demo["actions"][:], want["action"])
            assert np.array_equal(demo["rewards"][:], want["next.reward"])
            assert demo["dones"][:].tolist() == [0] * (n - 1) + [1]
            assert np.array_equal(demo["states"][:], want["privileged.robot_pose"])
            assert np.array_equal(demo.attrs["final_pose"], ds.runs["final_pose"][i])
        for key, code in (("train", 0), ("valid", 1), ("test", 2)):
            names = [n.decode() for n in f[f"mask/{key}"][:]]
            assert names == [f"demo_{i}" for i in np.flatnonzero(ds.runs["split"] == code)]
    # env_args rebuild the environment the runs were played in.
    import marxbot_mj

    environment = marxbot_mj.load(env["env_name"], **env["env_kwargs"])
    assert environment.task.config.wheel_noise == 0.02


def test_robomimic_options(source, tmp_path):
    out = tmp_path / "small.hdf5"
    config = ExportConfig(format="robomimic", next_obs=False, compression="gzip", split="test")
    export(source, out, config)
    ds = Dataset.open(source)
    runs = np.flatnonzero(ds.runs["split"] == 2)
    with h5py.File(out, "r") as f:
        assert sorted(f["data"]) == sorted(f"demo_{i}" for i in runs)
        assert list(f["mask"]) == ["test"]
        demo = f[f"data/demo_{runs[0]}"]
        assert "next_obs" not in demo and demo["obs/scan_distance"].compression == "gzip"
        want = expected(ds, [runs[0]])
        assert np.array_equal(demo["obs/scan_distance"][:], want["observation.scan_distance"])


def test_bad_input_is_refused_with_the_fix(source, tmp_path, capsys):
    lerobot = ExportConfig(format="lerobot")
    with pytest.raises(ValueError, match="is not a dataset"):
        export(tmp_path, tmp_path / "out", lerobot)
    with pytest.raises(ValueError, match="unknown format 'csv'"):
        ExportConfig(format="csv")
    with pytest.raises(SystemExit) as exit_:
        main(["export", str(source), "--format", "csv", "--out", str(tmp_path / "x")])
    assert exit_.value.code == 2
    assert "invalid choice: 'csv'" in capsys.readouterr().err
    # An --out holding other files is refused and left alone.
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds files that `marxbot-mj export --format lerob"):
        export(source, busy, lerobot, overwrite=True)
    assert (busy / "notes.txt").read_text() == "mine"
    other = tmp_path / "other.hdf5"
    other.write_text("not hdf5")
    with pytest.raises(ValueError, match="a file marxbot-mj did not write as a robomimic exp"):
        export(source, other, ExportConfig(format="robomimic"), overwrite=True)
    assert other.read_text() == "not hdf5"
    with pytest.raises(ExportError, match="give --out FILE.hdf5"):
        export(source, tmp_path / "demos", ExportConfig(format="robomimic"))
    # An earlier export is replaced only with --overwrite.
    done = tmp_path / "done"
    export(source, done, lerobot)
    with pytest.raises(ValueError, match="pass --overwrite"):
        export(source, done, lerobot)
    export(source, done, ExportConfig(format="lerobot", split="test"), overwrite=True)
    assert json.loads((done / "meta/info.json").read_text())["total_episodes"] < 14
    # An unfinished dataset is refused with the command that finishes it.
    partial = tmp_path / "partial"
    generate(GenerateConfig(runs=3, seed=0), partial, threads=1, progress=False)
    zarr.open_group(partial / "dataset.zarr", mode="r+").attrs["complete"] = False
    with pytest.raises(ExportError, match="unfinished dataset"):
        export(partial, tmp_path / "p", lerobot)


def test_a_failed_export_leaves_the_previous_one(source, tmp_path, monkeypatch):
    from marxbot_mj.data.export import lerobot

    out = tmp_path / "lerobot"
    export(source, out, ExportConfig(format="lerobot"))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def crash(episodes, root, config):
        (root / "meta").mkdir()
        (root / "meta/info.json").write_text("{}")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(lerobot, "write", crash)
    with pytest.raises(OSError, match="No space"):
        export(source, out, ExportConfig(format="lerobot"), overwrite=True)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["lerobot"]  # no partial copy left


def test_command_line_export(source, tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    argv = [
        "export",
        str(source),
        "--format",
        "robomimic",
        "--out",
        str(out),
        "--action",
        "applied",
    ]
    assert main(argv) == 0
    assert "robomimic: 14 episodes" in capsys.readouterr().out
    with h5py.File(out, "r") as f:
        ds = Dataset.open(source)
        assert np.array_equal(f["data/demo_3/actions"][:], ds.run(3)["applied_command"])
    assert main(argv) == 2
    assert "pass --overwrite" in capsys.readouterr().err
