"""Dataset reliability: atomic block commits, repair on resume, damage found and named, only our
folders written or deleted. Every fault is injected (a write made to fail half-way, a chunk file
deleted, a byte flipped, a file truncated), never timed."""

import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import zarr

import marxbot_mj.data.commit as commit_module
import marxbot_mj.data.dataset as dataset_module
from marxbot_mj.data.dataset import (
    OWN_FILES,
    RUN_KEYS,
    STEP_KEYS,
    Dataset,
    DatasetDamaged,
    DatasetError,
    check_dataset,
)
from marxbot_mj.data.output import OutputError
from marxbot_mj.data.writer import DatasetWriter

ATTRS = {"config": {"task": "fixed_goal", "station": "mono", "runs": 240, "seed": 7}}
RUNS = 240  # about 11 000 steps: two scan chunks (8192 steps each), one of the others
BLOCKS = (70, 90, 80)  # the reference dataset's blocks of runs


def _length(run: int) -> int:
    return 20 + (run * 37) % 53


def _random(rng: np.random.Generator, shape: tuple[int, ...], dtype: str) -> np.ndarray:
    if dtype == "bool":
        return rng.random(shape) < 0.5
    if dtype in ("uint8", "uint64"):
        return rng.integers(0, 255, shape).astype(dtype)
    if dtype == "int32":
        return rng.integers(-1, 200, shape).astype(dtype)
    return rng.standard_normal(shape).astype(dtype)


def make_runs(first: int, count: int) -> tuple[dict, dict]:
    """Runs first..first+count-1 as `append` takes them; each run's rows depend only on its
    index, so any split into blocks holds the same rows."""
    steps = {k: [] for k in STEP_KEYS}
    runs = {k: [] for k in RUN_KEYS}
    for run in range(first, first + count):
        rng = np.random.default_rng(run)
        for key, (shape, dtype, _) in STEP_KEYS.items():
            steps[key].append(_random(rng, (_length(run), *shape), dtype))
        for key, (shape, dtype, _) in RUN_KEYS.items():
            runs[key].append(_random(rng, shape, dtype))
    return (
        {k: np.concatenate(v) for k, v in steps.items()},
        {"length": [_length(r) for r in range(first, first + count)]}
        | {k: np.array(v) for k, v in runs.items()},
    )


def write(path, blocks=BLOCKS, *, finish=True, attrs=ATTRS) -> DatasetWriter:
    writer = DatasetWriter(path, attrs)
    first = writer.completed_runs
    for count in blocks:
        writer.append(*make_runs(first, count))
        first += count
    if finish:
        writer.finish({"runs": first})
    return writer


def assert_same_rows(dataset: Dataset, reference: Dataset) -> None:
    n, steps = dataset.num_runs, dataset.num_steps
    assert np.array_equal(dataset.episode_ends, reference.episode_ends[:n])
    for key in STEP_KEYS:
        assert np.array_equal(dataset.steps(keys=[key])[key], reference.steps()[key][:steps]), key
    for key in RUN_KEYS:
        assert np.array_equal(dataset.runs[key], reference.runs[key][:n]), key


@pytest.fixture(scope="module")
def reference_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("reference")
    write(path)
    return path


@pytest.fixture()
def copy(reference_dir, tmp_path):
    """A fresh copy of the reference dataset, to damage."""
    target = tmp_path / "copy"
    shutil.copytree(reference_dir, target)
    return target


def store(path):
    return path / "dataset.zarr"


def flip_byte(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset % len(data)] ^= 0x5A
    path.write_bytes(bytes(data))


# --------------------------------------------------------------------------- the commit record


def test_the_reference_is_intact_and_readable_with_plain_zarr(reference_dir):
    dataset = Dataset.open(reference_dir, verify=True)
    assert dataset.num_runs == RUNS and dataset.complete
    assert dataset.record.block_runs == tuple(np.cumsum(BLOCKS))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the commit record is a zarr group, not a stray file
        group = zarr.open_group(store(reference_dir), mode="r")
        names = [name for name, _ in group.members(max_depth=None)]
    assert "commit" in names
    n = group["commit"].attrs["runs"]
    assert n == RUNS and group["meta/episode_ends"][n - 1] == dataset.num_steps


def test_block_boundaries_do_not_change_the_contents(reference_dir, tmp_path):
    write(tmp_path / "one", blocks=(RUNS,))
    write(tmp_path / "many", blocks=(1, 2, 117, 120))
    reference = Dataset.open(reference_dir)
    for path in (tmp_path / "one", tmp_path / "many"):
        dataset = Dataset.open(path, verify=True)
        assert dataset.num_runs == RUNS
        assert_same_rows(dataset, reference)


def torn_append(monkeypatch, key: str):
    """From now on, appending to array `key` lands the new shape (zarr writes zarr.json first)
    and then fails before the chunk data."""
    original = zarr.Array.append

    def append(self, data, axis=0):
        if self.path != key:
            return original(self, data, axis)
        self.resize((self.shape[0] + len(data), *self.shape[1:]))
        raise OSError("disk full")

    monkeypatch.setattr(zarr.Array, "append", append)
    return original


def committed_rows(key: str, runs: int, steps: int) -> int:
    return steps if key.startswith("data/") else runs


@pytest.mark.parametrize("key", ["data/scan_distance", "meta/seed", "meta/episode_ends"])
def test_a_crash_inside_a_commit_loses_no_committed_run(reference_dir, tmp_path, monkeypatch, key):
    path = tmp_path / "torn"
    writer = write(path, blocks=BLOCKS[:1], finish=False)
    runs, steps = BLOCKS[0], int(sum(_length(r) for r in range(BLOCKS[0])))
    original = torn_append(monkeypatch, key)
    with pytest.raises(OSError, match="disk full"):
        writer.append(*make_runs(BLOCKS[0], BLOCKS[1]))
    monkeypatch.setattr(zarr.Array, "append", original)

    torn = zarr.open_group(store(path), mode="r")[key]
    assert torn.shape[0] > committed_rows(key, runs, steps)  # the new shape landed...
    assert not torn[committed_rows(key, runs, steps) :].any()  # ...its rows read as fill values
    reference = Dataset.open(reference_dir)
    partial = Dataset.open(path, verify=True)
    assert (partial.num_runs, partial.num_steps) == (runs, steps)
    assert_same_rows(partial, reference)

    assert DatasetWriter(path, ATTRS).completed_runs == runs  # the resume repairs...
    group = zarr.open_group(store(path), mode="r")
    for array_key in dataset_module.ARRAYS:  # ...cutting every array back to the record
        assert group[array_key].shape[0] == committed_rows(array_key, runs, steps), array_key
    write(path, blocks=BLOCKS[1:])
    final = Dataset.open(path, verify=True)
    assert final.num_runs == RUNS and final.complete
    assert_same_rows(final, reference)


def test_a_crash_while_publishing_the_record_keeps_the_previous_one(
    reference_dir, tmp_path, monkeypatch
):
    path = tmp_path / "unpublished"
    writer = write(path, blocks=BLOCKS[:1], finish=False)
    before = (store(path) / "commit" / "zarr.json").read_bytes()

    def no_replace(source, target):
        raise OSError("no space left for the rename")

    monkeypatch.setattr(commit_module.os, "replace", no_replace)
    with pytest.raises(OSError, match="rename"):
        writer.append(*make_runs(BLOCKS[0], BLOCKS[1]))
    monkeypatch.undo()
    assert (store(path) / "commit" / "zarr.json").read_bytes() == before
    assert not list((store(path) / "commit").glob("*.partial"))
    assert Dataset.open(path, verify=True).num_runs == BLOCKS[0]
    write(path, blocks=BLOCKS[1:])
    assert_same_rows(Dataset.open(path, verify=True), Dataset.open(reference_dir))


def test_a_killed_writers_temporary_record_is_ignored_and_removed(copy):
    leftover = store(copy) / "commit" / "zarr.json.x1y2.partial"
    leftover.write_bytes(b'{"zarr_format": 3, "node_type": "gr')  # torn mid-write
    assert Dataset.open(copy).num_runs == RUNS
    DatasetWriter(copy, ATTRS)
    assert not leftover.exists()


def test_a_failed_commit_stops_the_writer_until_it_is_reopened(tmp_path, monkeypatch):
    path = tmp_path / "failed"
    writer = write(path, blocks=BLOCKS[:1], finish=False)
    original = torn_append(monkeypatch, "meta/split")
    with pytest.raises(OSError):
        writer.append(*make_runs(BLOCKS[0], BLOCKS[1]))
    monkeypatch.setattr(zarr.Array, "append", original)
    # the failed block's runs are gone from this writer: a later block would leave a gap
    with pytest.raises(DatasetError, match=rf"reopen.*resume after run {BLOCKS[0]}"):
        writer.append(*make_runs(BLOCKS[0] + BLOCKS[1], 5))
    with pytest.raises(DatasetError, match="not finished"):
        writer.finish({})
    assert DatasetWriter(path, ATTRS).completed_runs == BLOCKS[0]


def test_ctrl_c_during_a_commit_is_held_until_the_block_is_committed(tmp_path, monkeypatch):
    path = tmp_path / "interrupted"
    writer = write(path, blocks=BLOCKS[:1], finish=False)
    original = zarr.Array.append

    def append(self, data, axis=0):
        if self.path == "data/scan_colour":
            signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of the block
        return original(self, data, axis)

    monkeypatch.setattr(zarr.Array, "append", append)
    with pytest.raises(KeyboardInterrupt):
        writer.append(*make_runs(BLOCKS[0], BLOCKS[1]))
    assert Dataset.open(path, verify=True).num_runs == BLOCKS[0] + BLOCKS[1]


def test_an_interrupted_creation_starts_afresh(tmp_path, monkeypatch):
    path = tmp_path / "half_created"
    original = zarr.Group.create_array
    calls = []

    def create_array(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            raise OSError("killed")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(zarr.Group, "create_array", create_array)
    with pytest.raises(OSError, match="killed"):
        DatasetWriter(path, ATTRS)
    monkeypatch.undo()
    assert (store(path) / "zarr.json").exists() and not (store(path) / "commit").exists()
    write(path, blocks=(10,))
    assert Dataset.open(path, verify=True).num_runs == 10


def test_a_store_with_data_but_no_record_is_refused_not_emptied(copy):
    (store(copy) / "commit" / "zarr.json").unlink()
    for open_it in (lambda: Dataset.open(copy), lambda: DatasetWriter(copy, ATTRS)):
        with pytest.raises(DatasetDamaged, match="commit record.*missing"):
            open_it()
    assert (store(copy) / "data" / "scan_distance" / "c" / "0" / "0").exists()
    DatasetWriter(copy, ATTRS, overwrite=True)  # --overwrite replaces it
    assert Dataset.open(copy).num_runs == 0


def test_resume_appends_after_the_committed_runs(reference_dir, tmp_path):
    path = tmp_path / "resumed"
    write(path, blocks=BLOCKS[:2], finish=False)
    assert not Dataset.open(path).complete
    write(path, blocks=BLOCKS[2:])
    assert_same_rows(Dataset.open(path, verify=True), Dataset.open(reference_dir))


@pytest.mark.parametrize(
    ("runs", "message"),
    [
        ({"length": [3, 0]}, "at least one step"),
        ({"length": [3, 4]}, r"data/scan_distance has shape \(6, 180\), expected \(7, 180\)"),
        ({}, r"runs\['length'\]"),
    ],
)
def test_append_refuses_a_block_that_does_not_add_up(tmp_path, runs, message):
    steps, meta = make_runs(0, 2)
    steps = {k: v[:6] for k, v in steps.items()}
    meta = {k: v for k, v in meta.items() if k != "length"} | runs
    writer = DatasetWriter(tmp_path, ATTRS)
    with pytest.raises(ValueError, match=message):
        writer.append(steps, meta)
    assert Dataset.open(tmp_path).num_runs == 0


# --------------------------------------------------------------------------- validation on open


@pytest.mark.parametrize(
    ("row", "value", "message"),
    [
        (0, 0, "run 0 ends at row 0; episode ends must be positive"),
        (5, None, "not strictly increasing: run 5"),  # None: the previous run's end
        (RUNS - 1, 10**6, "the last run ends at row 1000000; the commit record commits"),
    ],
)
def test_episode_ends_are_validated_on_open(copy, row, value, message):
    ends = zarr.open_group(store(copy), mode="r+")["meta/episode_ends"]
    ends[row] = ends[row - 1] if value is None else value
    with pytest.raises(DatasetDamaged, match=f"meta/episode_ends: {message}"):
        Dataset.open(copy)
    with pytest.raises(DatasetDamaged, match="meta/episode_ends"):
        DatasetWriter(copy, ATTRS)  # a resume does not build on it either


@pytest.mark.parametrize("key", ["data/robot_pose", "meta/reached", "meta/episode_ends"])
def test_an_array_shorter_than_the_record_is_refused(copy, key):
    array = zarr.open_group(store(copy), mode="r+")[key]
    array.resize((array.shape[0] - 3, *array.shape[1:]))
    with pytest.raises(DatasetDamaged, match=f"{key}: has {array.shape[0]} rows; the commit"):
        Dataset.open(copy)


def test_a_deleted_chunk_is_found_on_open_not_read_as_zeros(copy):
    (store(copy) / "data" / "scan_distance" / "c" / "1" / "0").unlink()
    scans = zarr.open_group(store(copy), mode="r")["data/scan_distance"]
    assert not scans[8192:8200].any()  # the fault: plain zarr reads fill values, silently
    with pytest.raises(DatasetDamaged) as caught:
        Dataset.open(copy)
    assert "data/scan_distance chunk c/1/0: chunk file missing (rows 8192-16383" in str(
        caught.value
    )
    assert f"marxbot-mj check {copy}" in str(caught.value)


def test_a_deleted_chunk_of_the_run_arrays_is_found_on_open(copy):
    (store(copy) / "meta" / "episode_ends" / "c" / "0").unlink()
    with pytest.raises(DatasetDamaged, match="meta/episode_ends chunk c/0: chunk file missing"):
        Dataset.open(copy)


def test_an_edited_commit_record_is_refused(copy):
    path = store(copy) / "commit" / "zarr.json"
    document = json.loads(path.read_text())
    document["attributes"]["runs"] -= 1
    path.write_text(json.dumps(document))
    with pytest.raises(DatasetDamaged, match="commit record: .*own checksum does not match"):
        Dataset.open(copy)


def test_edited_attributes_are_refused(copy):
    zarr.open_group(store(copy), mode="r+").attrs["config"] = {**ATTRS["config"], "seed": 8}
    with pytest.raises(DatasetDamaged, match="zarr.json: its attributes .* changed"):
        Dataset.open(copy)


# --------------------------------------------------------------------------- verification


def test_changed_bytes_that_still_decode_are_found_by_verify(copy):
    zarr.open_group(store(copy), mode="r+")["data/applied_command"][75] = [9.0, 9.0]
    dataset = Dataset.open(copy, verify=False)  # the layout is fine: only the checksums see it
    assert dataset.steps(keys=["applied_command"])["applied_command"][75].tolist() == [9.0, 9.0]
    with pytest.raises(DatasetDamaged) as caught:
        dataset.verify()
    (problem,) = caught.value.problems
    assert problem.where == "data/applied_command"
    assert "block 0 (rows 0-" in problem.message and "does not match its sha256" in problem.message
    with pytest.raises(DatasetDamaged, match="data/applied_command"):
        Dataset.open(copy)  # every reader verifies by default


@pytest.mark.parametrize("offset", [3, 20, 1000, -1])  # blosc header, data start, inside, end
def test_a_flipped_byte_in_a_chunk_is_found(copy, offset):
    chunk = store(copy) / "data" / "scan_distance" / "c" / "0" / "0"
    flip_byte(chunk, offset)
    with pytest.raises(DatasetDamaged) as caught:
        Dataset.open(copy, verify=True)
    assert all(p.where == "data/scan_distance" for p in caught.value.problems)
    assert "c/0/0" in str(caught.value)


@pytest.mark.parametrize("key", ["data/scan_colour", "data/scan_distance"])
def test_a_truncated_chunk_is_found_on_open(copy, key):
    # random colours do not compress: blosc stores them as a plain copy, and decodes a
    # truncated copy without an error; the frame size recorded in the header still differs
    chunk = store(copy) / key / ("c/0/0/0" if key == "data/scan_colour" else "c/0/0")
    size = chunk.stat().st_size
    chunk.write_bytes(chunk.read_bytes()[: size // 2])
    pattern = rf"{key} chunk c/0/0[/0]*: is {size // 2} bytes, {size} bytes in its blosc header"
    with pytest.raises(DatasetDamaged, match=pattern):
        Dataset.open(copy)
    assert [p.where for p in check_dataset(copy).problems] == [key]


def test_a_chunk_that_does_not_decode_is_a_clear_error_when_read(copy):
    chunk = store(copy) / "data" / "scan_distance" / "c" / "1" / "0"
    data = chunk.read_bytes()
    chunk.write_bytes(data[:16] + bytes(64) + data[80:])  # block offsets zeroed, size kept
    dataset = Dataset.open(copy, verify=False)  # the files are all there, right sizes
    with pytest.raises(DatasetDamaged) as caught:
        dataset.steps(keys=["scan_distance"])  # training reads it: no blosc traceback
    (problem,) = caught.value.problems
    assert str(problem).startswith("data/scan_distance chunk c/1/0: does not decode")
    assert dataset.run(0)["scan_distance"].shape[1] == 180  # run 0 lies in the intact chunk c/0/0
    with pytest.raises(DatasetDamaged, match="data/scan_distance chunk c/1/0: does not decode"):
        dataset.verify()


def test_check_reports_an_intact_dataset(reference_dir):
    report = check_dataset(reference_dir)
    assert report.ok and report.problems == []
    assert (report.runs, report.blocks, report.complete) == (RUNS, len(BLOCKS), True)
    assert report.steps == Dataset.open(reference_dir).num_steps
    assert "intact" in report.format() and report.to_dict()["ok"] is True


def test_check_lists_every_problem_once(copy):
    (store(copy) / "data" / "scan_distance" / "c" / "0" / "0").unlink()
    zarr.open_group(store(copy), mode="r+")["meta/final_pose"][200] = [1.0, 2.0, 3.0]
    flip_byte(store(copy) / "data" / "heading_error" / "c" / "0", 40)
    report = check_dataset(copy)
    assert not report.ok and report.runs == RUNS
    places = sorted(p.where for p in report.problems)
    assert places == ["data/heading_error", "data/scan_distance", "meta/final_pose"]
    assert "block 2 (rows 160-239" in next(str(p) for p in report.problems if "final" in p.where)
    assert "DAMAGED (3 problems)" in report.format()


def test_check_reports_an_unreadable_record_and_an_unfinished_dataset(tmp_path):
    write(tmp_path / "partial", blocks=(5,), finish=False)
    report = check_dataset(tmp_path / "partial")
    assert report.ok and not report.complete and report.runs == 5
    (store(tmp_path / "partial") / "commit" / "zarr.json").write_text("{")
    report = check_dataset(tmp_path / "partial")
    assert report.runs is None and "commit record" in str(report.problems[0])


def test_check_of_a_folder_that_is_not_a_dataset_raises(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        check_dataset(tmp_path)
    zarr.open_group(tmp_path / "dataset.zarr", mode="w")
    with pytest.raises(DatasetError, match="not a marxbot-mj dataset"):
        check_dataset(tmp_path)


# --------------------------------------------------------------------------- folders we own


@pytest.mark.parametrize("kind", ["plain zarr group", "folder of files", "link to our dataset"])
def test_overwrite_refuses_to_delete_a_store_that_is_not_ours(tmp_path, copy, kind):
    folder = tmp_path / "out"
    folder.mkdir()
    foreign = folder / "dataset.zarr"
    if kind == "plain zarr group":
        zarr.open_group(foreign, mode="w").create_array("x", shape=(3,), dtype="int8")
    elif kind == "folder of files":
        foreign.mkdir()
        (foreign / "precious.txt").write_text("keep")
    else:
        foreign.symlink_to(store(copy), target_is_directory=True)
    before = sorted(p.name for p in foreign.iterdir())
    for overwrite in (False, True):
        with pytest.raises(OutputError, match="holds files that `marxbot-mj generate` did not"):
            DatasetWriter(folder, ATTRS, overwrite=overwrite)
    assert sorted(p.name for p in foreign.iterdir()) == before
    assert sorted(p.name for p in folder.iterdir()) == ["dataset.zarr"]  # no lock, no manifest


def test_overwrite_replaces_our_dataset(copy):
    writer = DatasetWriter(copy, {"config": {"other": True}}, overwrite=True)
    assert writer.completed_runs == 0 and Dataset.open(copy).config == {"other": True}


def test_an_interrupted_overwrite_can_be_overwritten_again(copy, monkeypatch):
    original, removed = os.unlink, []

    def unlink(path, *args, **kwargs):
        removed.append(path)
        if len(removed) == 3:
            raise OSError("killed while deleting")
        return original(path, *args, **kwargs)

    monkeypatch.setattr(os, "unlink", unlink)
    with pytest.raises(OSError, match="killed"):
        DatasetWriter(copy, ATTRS, overwrite=True)
    monkeypatch.undo()
    assert len(removed) == 3 and (copy / "manifest.json").exists()  # still ours
    DatasetWriter(copy, ATTRS, overwrite=True).close()
    assert Dataset.open(copy).num_runs == 0


def test_a_folder_with_a_summary_and_foreign_files_is_refused_naming_them(tmp_path):
    for name in ("summary.json", "notes.txt", "results.csv"):
        (tmp_path / name).write_text("keep")
    for overwrite in (False, True):
        with pytest.raises(OutputError, match=r"did not write \(notes.txt, results.csv, summ"):
            DatasetWriter(tmp_path, ATTRS, overwrite=overwrite)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "notes.txt",
        "results.csv",
        "summary.json",
    ]


def test_a_users_file_in_a_dataset_folder_is_kept_through_resume_and_overwrite(copy):
    (copy / "notes.txt").write_text("mine")
    DatasetWriter(copy, ATTRS).close()  # resumed: the manifest says the folder is ours
    DatasetWriter(copy, ATTRS, overwrite=True).close()
    assert (copy / "notes.txt").read_text() == "mine"
    assert not (copy / "dataset.zarr" / "data").exists() or Dataset.open(copy).num_runs == 0


def test_a_folder_of_our_names_without_a_manifest_is_refused(tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "old.png").write_bytes(b"png")
    with pytest.raises(OutputError, match="did not write"):
        write(tmp_path, blocks=(3,))
    assert (tmp_path / "figures" / "old.png").read_bytes() == b"png"
    write(tmp_path / "new", blocks=(3,))  # the positive control: a new folder receives it
    assert Dataset.open(tmp_path / "new").num_runs == 3


def test_our_file_list_names_what_our_commands_write():
    from marxbot_mj.data.output import LOCK_NAME, MANIFEST_NAME
    from marxbot_mj.data.pending import FOLDER
    from marxbot_mj.plots import FIGURES_DIR
    from marxbot_mj.recording import RECORDINGS_DIR

    own = {"dataset.zarr", "summary.json", FIGURES_DIR, RECORDINGS_DIR, FOLDER}
    own |= {LOCK_NAME, MANIFEST_NAME}
    assert own == set(OWN_FILES)


def test_a_second_writer_of_a_folder_is_refused_until_the_first_is_done(tmp_path):
    first = write(tmp_path, blocks=(2,), finish=False)
    held = rf"being written by process {os.getpid()} \(`.*`\): wait"
    with pytest.raises(OutputError, match=held):
        DatasetWriter(tmp_path, ATTRS)
    first.append(*make_runs(2, 1))  # the refusal touched nothing of the first's
    first.finish({"runs": 3})
    assert DatasetWriter(tmp_path, ATTRS).completed_runs == 3  # released by finish


def test_the_writer_lock_dies_with_its_process(tmp_path):
    """A writer killed mid-run (no finish, no close) leaves a folder the next one resumes."""
    code = (
        "import os, sys; sys.path.insert(0, sys.argv[2]); "
        "from test_dataset import write; write(sys.argv[1], blocks=(2,), finish=False); "
        "os.kill(os.getpid(), 9)"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path), str(Path(__file__).parent)])
    assert DatasetWriter(tmp_path, ATTRS).completed_runs == 2


def test_fsync_reaches_every_file_of_a_block(tmp_path, monkeypatch):
    """The block's chunk files and metadata are flushed before the record that commits them."""
    synced = []
    original = commit_module.fsync_path
    monkeypatch.setattr(commit_module, "fsync_path", lambda p: (synced.append(p), original(p)))
    writer = DatasetWriter(tmp_path, ATTRS)
    synced.clear()
    writer.append(*make_runs(0, 200))  # 8192 < steps: two scan chunks
    record_dir = store(tmp_path) / "commit"
    assert synced[-1] == record_dir  # the record's rename, last
    before_record = {os.fspath(p) for p in synced[:-1]}
    for name in ("data/scan_distance/c/0/0", "data/scan_distance/c/1/0", "meta/episode_ends/c/0"):
        assert os.fspath(store(tmp_path) / name) in before_record, name
