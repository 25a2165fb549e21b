"""Checkpoints: round trip, refusal of damaged files and of other architectures, atomic writes."""

import os

import pytest
import torch
from safetensors.torch import save_file

from training.net import checkpoint as ckpt
from training.net.build import build_model
from training.net.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint
from training.net.config import NETWORKS


def _saved(tmp_path, name="maxpool+dropout"):
    torch.manual_seed(0)
    model = build_model(NETWORKS[name])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.rand(8, 4, 180)).sum().backward()
    optimizer.step()
    info = {"model": NETWORKS[name].to_dict(), "history": [{"epoch": 1, "val_loss": 0.5}]}
    rng = {"torch": torch.get_rng_state()}
    path = save_checkpoint(
        tmp_path / "run",
        info,
        model.state_dict(),
        last=model.state_dict(),
        optimizer=optimizer.state_dict(),
        rng=rng,
    )
    return path, model, optimizer, rng["torch"]


def test_round_trip(tmp_path):
    path, model, optimizer, rng = _saved(tmp_path)
    assert path == tmp_path / "run" / ckpt.FILE_NAME
    loaded = load_checkpoint(tmp_path / "run")  # the folder or the file
    assert loaded.info["history"] == [{"epoch": 1, "val_loss": 0.5}]
    assert loaded.model_config == NETWORKS["maxpool+dropout"]
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.model[key], value) and torch.equal(loaded.last[key], value)
    restored = load_model(path)
    assert not restored.training
    scan = torch.rand(3, 4, 180)
    torch.testing.assert_close(restored(scan), model.eval()(scan))
    params = list(build_model(NETWORKS["maxpool+dropout"]).parameters())
    fresh = torch.optim.Adam(params, lr=1e-3)
    fresh.load_state_dict(loaded.optimizer)
    for new, old in zip(params, model.parameters(), strict=True):
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(fresh.state[new][name], optimizer.state[old][name])
    assert fresh.param_groups[0]["lr"] == 1e-3
    assert torch.equal(loaded.rng["torch"], rng)


def test_another_architecture_is_refused(tmp_path):
    path, _, _, _ = _saved(tmp_path)
    with pytest.raises(CheckpointError, match="maxpool\\+dropout network, not the baseline"):
        load_model(path, NETWORKS["baseline"])


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint at .*marxbot-mj train"):
        load_checkpoint(tmp_path / "nothing")


def test_a_file_that_is_no_run_is_refused_without_suggesting_it_as_a_run_folder(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# notes\n")
    with pytest.raises(CheckpointError, match="README.md is a file, not a training run") as error:
        load_checkpoint(readme)
    assert "--out " + str(readme) not in str(error.value)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage"])
def test_damaged_file_is_refused(tmp_path, damage):
    path, _, _, _ = _saved(tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[-100] ^= 0xFF  # inside the tensor data: only the checksum notices
    else:
        data = bytearray(b"not a checkpoint at all" * 10)
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="damaged"):
        load_checkpoint(path)


def test_safetensors_file_of_someone_else_is_refused(tmp_path):
    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(path))
    with pytest.raises(CheckpointError, match="not a marxbot-mj checkpoint"):
        load_checkpoint(path)


def test_weights_that_do_not_fit_are_refused(tmp_path):
    model = build_model(NETWORKS["baseline"])
    info = {"model": NETWORKS["maxpool"].to_dict()}  # claims another network
    path = save_checkpoint(tmp_path / "x.safetensors", info, model.state_dict())
    with pytest.raises(CheckpointError, match="do not fit"):
        load_model(path)


def test_interrupted_write_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    path, _, _, _ = _saved(tmp_path)
    before = path.read_bytes()

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(
            path,
            {"model": NETWORKS["baseline"].to_dict()},
            build_model(NETWORKS["baseline"]).state_dict(),
        )
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary left
    assert load_checkpoint(path).model_config == NETWORKS["maxpool+dropout"]


def test_edited_metadata_is_refused(tmp_path):
    """Rewriting the header's info (say, the task a network was trained for) with a valid
    safetensors layout breaks the checksum: the info is covered too."""
    import json

    from safetensors import safe_open
    from safetensors.torch import save

    path, _, _, _ = _saved(tmp_path)
    with safe_open(str(path), framework="pt") as file:
        metadata = file.metadata()
        tensors = {name: file.get_tensor(name) for name in file.keys()}  # noqa: SIM118
    info = json.loads(metadata["info"])
    info["dataset"] = {"task": "ring_goal", "station": "poly"}
    metadata["info"] = json.dumps(info)
    path.write_bytes(save(tensors, metadata=metadata))
    with pytest.raises(CheckpointError, match="damaged or was edited"):
        load_checkpoint(path)
