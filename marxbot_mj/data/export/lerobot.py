"""LeRobot dataset format v3.0, written with pyarrow and pandas (no lerobot install needed).

    OUT/
      meta/info.json                               codebase_version "v3.0", fps, features, ...
      meta/stats.json                              per feature: min max mean std count q01..q99
      meta/tasks.parquet                           task string (index "task") -> task_index
      meta/episodes/chunk-000/file-000.parquet     one row per episode (offsets, stats/...)
      meta/marxbot.json                            what it was exported from (ours)
      data/chunk-000/file-000.parquet              one row per frame, one row group per episode

Files roll over to file-001, ... at `data_file_size_mb` (LeRobot's data_files_size_in_mb), and
to chunk-001 after 1000 files (chunks_size); an episode never spans two files. The column types
are those LeRobot's loader casts the files to (`get_hf_features_from_features`): scalars plain,
vectors fixed-size lists, the (180, 3) colours the list<list> storage of `datasets.Array2D`.

Beside the named observations, the two keys LeRobot's policies read (ACT and Diffusion Policy
take `observation.state`, `observation.environment_state` and `observation.images.*`):
`observation.environment_state`, the scan in one vector (180 distances, then the 180 x 3 colours
/ 255), and `observation.state`, the goal (x, y, yaw) and the last applied command.
Sources followed: docs/EXPORT.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from marxbot_mj.data.export.config import ExportConfig
from marxbot_mj.data.export.source import Episodes, provenance
from marxbot_mj.data.export.stats import feature_stats
from marxbot_mj.data.output import OutputKind
from marxbot_mj.world import constants as C

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "marxbot"
FPS = round(1 / C.CONTROL_TIMESTEP)  # 10: one frame per control step
CHUNKS_SIZE = 1000  # LeRobot's DEFAULT_CHUNK_SIZE: files per chunk folder
VIDEO_FILE_SIZE_IN_MB = 200  # LeRobot's default; no videos here
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PER_ROW_GROUP = 10  # of meta/episodes, as LeRobot flushes its metadata buffer
_INDEX_COLUMNS = ("episode_index", "index", "frame_index", "task_index", "timestamp")
_DICTIONARY_COLUMNS = ("observation.scan_colour", "tasks", "marxbot/split")


def _leaf(field: pa.Field) -> str:
    """The parquet path of a column's values: `name.list.element` per level of lists."""
    path, kind = field.name, field.type
    while pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind):
        path, kind = path + ".list.element", kind.value_type
    return path


# observation.environment_state: the distances, then the colours ray by ray (r, g, b).
ENVIRONMENT_STATE_NAMES = [f"distance_{i:03d}" for i in range(C.SCAN_RAYS)] + [
    f"{channel}_{i:03d}" for i in range(C.SCAN_RAYS) for channel in ("red", "green", "blue")
]
# observation.state: the goal pose, then the wheel command applied at the step before.
STATE_NAMES = ["goal_x", "goal_y", "goal_yaw", "last_left_wheel", "last_right_wheel"]


def features() -> dict[str, dict[str, Any]]:
    """info.json's features, in column order: ours, then LeRobot's five default ones."""
    rays = [f"ray_{i:03d}" for i in range(C.SCAN_RAYS)]
    return {
        "observation.scan_distance": {"dtype": "float32", "shape": [C.SCAN_RAYS], "names": rays},
        "observation.scan_colour": {
            "dtype": "uint8",
            "shape": [C.SCAN_RAYS, 3],
            "names": ["ray", "channel"],
        },
        "observation.goal": {
            "dtype": "float32",
            "shape": [4],
            "names": ["x", "y", "cos_yaw", "sin_yaw"],
        },
        "observation.environment_state": {
            "dtype": "float32",
            "shape": [len(ENVIRONMENT_STATE_NAMES)],
            "names": ENVIRONMENT_STATE_NAMES,
        },
        "observation.state": {
            "dtype": "float32",
            "shape": [len(STATE_NAMES)],
            "names": STATE_NAMES,
        },
        # Not under observation.: LeRobot's policies take every observation.* key as an input,
        # and a policy that sees the true pose has nothing to learn from the scan.
        "privileged.robot_pose": {"dtype": "float64", "shape": [3], "names": ["x", "y", "yaw"]},
        "action": {"dtype": "float32", "shape": [2], "names": ["left_wheel", "right_wheel"]},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def environment_state(episodes: Episodes) -> np.ndarray:
    """(T, 720) float32: the 180 distances (m), then the 180 x 3 colours / 255 (in [0, 1]),
    ray by ray, r g b."""
    out = np.empty((episodes.frames, C.SCAN_RAYS * 4), dtype=np.float32)
    out[:, : C.SCAN_RAYS] = episodes.scan_distance
    colours = episodes.scan_colour.reshape(episodes.frames, -1)
    np.divide(colours, np.float32(255), out=out[:, C.SCAN_RAYS :], dtype=np.float32)  # no copies
    return out


def robot_state(episodes: Episodes) -> np.ndarray:
    """(T, 5) float32: the goal (x, y in m, yaw in rad), then the command applied at the step
    before (left, right rim speed in m/s; zeros at an episode's first step)."""
    last = np.zeros_like(episodes.applied_command, dtype=np.float32)
    last[1:] = episodes.applied_command[:-1]
    last[episodes.starts] = 0
    return np.concatenate([episodes.goal_pose.astype(np.float32), last], axis=1)


def columns(episodes: Episodes) -> dict[str, np.ndarray]:
    """Every feature's values, (T, *shape), keyed as in `features()`."""
    frame_index = episodes.frame_index
    return {
        "observation.scan_distance": episodes.scan_distance,
        "observation.scan_colour": episodes.scan_colour,
        "observation.goal": episodes.goal,
        "observation.environment_state": environment_state(episodes),
        "observation.state": robot_state(episodes),
        "privileged.robot_pose": episodes.robot_pose,
        "action": episodes.action,
        "next.reward": episodes.reward,
        "next.done": episodes.done,
        "timestamp": (frame_index / FPS).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": episodes.episode_index,
        "index": np.arange(episodes.frames, dtype=np.int64),
        "task_index": np.zeros(episodes.frames, dtype=np.int64),
    }


def _arrow(values: np.ndarray) -> pa.Array:
    """A column in the arrow type LeRobot's loader casts it to for its shape."""
    flat = pa.array(values.reshape(-1))
    if values.ndim == 1:
        return flat
    if values.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
    rows, outer, inner = values.shape  # int32 offsets: blocks of frames keep them in range
    lists = pa.ListArray.from_arrays(np.arange(0, rows * outer * inner + 1, inner, np.int32), flat)
    return pa.ListArray.from_arrays(np.arange(0, rows * outer + 1, outer, np.int32), lists)


class _RollingFiles:
    """Parquet files at `template` (chunk and file indices), the next one begun once the current
    one reaches `limit` bytes on disk, as LeRobot's writer does."""

    def __init__(self, root: Path, template: str, schema: pa.Schema, limit: float):
        self.root, self.template, self.schema, self.limit = root, template, schema, limit
        self.chunk, self.file = 0, 0
        self.sink: pa.NativeFile | None = None
        self.writer: pq.ParquetWriter | None = None

    def location(self) -> tuple[int, int]:
        """(chunk, file) the next write goes to, rolling over first if the current one is full."""
        if self.sink is not None and self.sink.tell() >= self.limit:
            self.close()
            self.file += 1
            if self.file == CHUNKS_SIZE:  # LeRobot's update_chunk_file_indices
                self.chunk, self.file = self.chunk + 1, 0
        return self.chunk, self.file

    def write(self, table: pa.Table) -> tuple[int, int]:
        """Write `table` as one row group; returns the (chunk, file) it went to."""
        where = self.location()
        if self.writer is None:
            path = self.root / self.template.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.sink = pa.OSFile(str(path), "wb")
            # Statistics of the index columns only: they let readers skip row groups by
            # episode or frame; those of the list columns would cost more than they give.
            # Dictionary encoding only where it pays: the colours (few distinct values, a
            # third smaller file) and small columns.
            self.writer = pq.ParquetWriter(
                self.sink,
                self.schema,
                compression="snappy",
                use_dictionary=[_leaf(f) for f in self.schema if f.name in _DICTIONARY_COLUMNS],
                write_statistics=[f.name for f in self.schema if f.name in _INDEX_COLUMNS],
            )
        self.writer.write_table(table, row_group_size=max(table.num_rows, 1))
        return where

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.sink.close()
        self.writer, self.sink = None, None


def _frame_blocks(lengths: np.ndarray, frames: int = 1 << 16) -> list[tuple[int, int]]:
    """(first, last + 1) episode ranges of about `frames` frames each (arrow arrays per block
    keep list offsets in int32 and the memory of conversion bounded)."""
    ends = np.cumsum(lengths)
    blocks, first = [], 0
    while first < len(lengths):
        base = ends[first - 1] if first else 0
        last = int(np.searchsorted(ends, base + frames, side="right"))
        last = max(last, first + 1)
        blocks.append((first, last))
        first = last
    return blocks


def write(episodes: Episodes, root: Path, config: ExportConfig) -> None:
    """The whole dataset under `root` (an empty folder)."""
    feats = features()
    values = columns(episodes)
    limit = config.data_file_size_mb * 2**20
    starts, lengths = episodes.starts, episodes.lengths
    schema = pa.schema([(name, _arrow(values[name][:1]).type) for name in feats])
    data = _RollingFiles(root, DATA_PATH, schema, limit)
    located = np.zeros((episodes.count, 2), dtype=np.int64)  # data (chunk, file) per episode
    try:
        for first, last in _frame_blocks(lengths):
            a, b = starts[first], starts[last - 1] + lengths[last - 1]
            table = pa.table({name: _arrow(values[name][a:b]) for name in feats}, schema=schema)
            for e in range(first, last):
                rows = table.slice(starts[e] - a, lengths[e])
                located[e] = data.write(rows)  # one row group per episode, as LeRobot writes
    finally:
        data.close()
    stats = {name: feature_stats(values[name], starts, lengths) for name in feats}
    _write_episodes(root, episodes, located, {k: v[0] for k, v in stats.items()}, limit)
    overall = {name: v[1] for name, v in stats.items()}
    serial = {name: {k: v.tolist() for k, v in st.items()} for name, st in overall.items()}
    _write_json(root / "meta/stats.json", serial)
    tasks = pd.DataFrame({"task_index": [0]}, index=pd.Index([episodes.task], name="task"))
    tasks.to_parquet(root / "meta/tasks.parquet")
    _write_json(root / "meta/info.json", info(episodes, feats, config))
    _write_json(root / "meta/marxbot.json", provenance(episodes))


def _write_episodes(
    root: Path, episodes: Episodes, located: np.ndarray, stats: dict, limit: float
) -> None:
    lengths = episodes.lengths
    to_index = np.cumsum(lengths)
    meta = episodes.run_meta
    table: dict[str, pa.Array] = {
        "episode_index": pa.array(np.arange(episodes.count, dtype=np.int64)),
        "tasks": pa.array([[episodes.task]] * episodes.count, pa.list_(pa.string())),
        "length": pa.array(lengths),
        "data/chunk_index": pa.array(located[:, 0]),
        "data/file_index": pa.array(located[:, 1]),
        "dataset_from_index": pa.array(to_index - lengths),
        "dataset_to_index": pa.array(to_index),
    }
    for name, per_feature in stats.items():
        for stat, value in per_feature.items():
            table[f"stats/{name}/{stat}"] = _lists(value)
    # Ours, beside LeRobot's: which run each episode is and how it went.
    table.update(
        {
            "marxbot/run": pa.array(episodes.runs),
            "marxbot/split": pa.array(episodes.split_names(), pa.string()),
            "marxbot/seed": pa.array(meta["seed"]),
            "marxbot/reached": pa.array(meta["reached"]),
            "marxbot/steps_to_goal": pa.array(meta["steps_to_goal"]),
            "marxbot/initial_pose": _lists(meta["initial_pose"]),
            "marxbot/goal_pose": _lists(meta["goal_pose"]),
            "marxbot/final_pose": _lists(meta["final_pose"]),
        }
    )
    location = ("meta/episodes/chunk_index", "meta/episodes/file_index")
    schema = pa.table(table).schema
    schema = schema.append(pa.field(location[0], pa.int64())).append(
        pa.field(location[1], pa.int64())
    )
    whole = pa.table(table)
    files = _RollingFiles(root, EPISODES_PATH, schema, limit)
    try:
        for first in range(0, episodes.count, EPISODES_PER_ROW_GROUP):
            rows = whole.slice(first, EPISODES_PER_ROW_GROUP)
            chunk, file = files.location()  # each row names the file it is written to
            rows = rows.append_column(location[0], pa.array(np.full(rows.num_rows, chunk)))
            rows = rows.append_column(location[1], pa.array(np.full(rows.num_rows, file)))
            files.write(rows)
    finally:
        files.close()


def _lists(values: np.ndarray) -> pa.Array:
    """(E, ...) numbers as one (nested) list per row, as LeRobot stores per-episode stats."""
    array = pa.array(values.reshape(-1))
    for size in reversed(values.shape[1:]):
        array = pa.ListArray.from_arrays(np.arange(0, len(array) + 1, size, dtype=np.int32), array)
    return array


def info(episodes: Episodes, feats: dict, config: ExportConfig) -> dict[str, Any]:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": episodes.count,
        "total_frames": episodes.frames,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": _number(config.data_file_size_mb),
        "video_files_size_in_mb": VIDEO_FILE_SIZE_IN_MB,
        "fps": FPS,
        # LeRobot's splits are episode ranges; ours are per run: marxbot/split in meta/episodes.
        "splits": {"train": f"0:{episodes.count}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": feats,
    }


def _number(value: float) -> int | float:
    return int(value) if float(value).is_integer() else float(value)


def _write_json(path: Path, value: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(value, indent=4, ensure_ascii=False) + "\n")


def is_export(path: Path) -> bool:
    """A LeRobot export of ours written before folders carried a manifest (its provenance file
    is there)."""
    try:
        json.loads((path / "meta/marxbot.json").read_text())
        return json.loads((path / "meta/info.json").read_text())["codebase_version"].startswith("v")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


OUTPUT = OutputKind("LeRobot export", "export --format lerobot", ("meta", "data", "videos"),
                    legacy=is_export)  # fmt: skip
