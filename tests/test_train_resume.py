"""An interrupted run, resumed with the same command, ends bit for bit as the run it would have
been: best and last weights, Adam's state, the random generators, the best epoch and its loss,
the history and the report (docs/TRAINING.md, "rerunning the same command resumes").

Our recipe trains in a standardised scale and folds it into the saved network's last layer, so
its best weights go through the target scale saved in the checkpoint; the paper's recipe (the
tests in test_training.py) does not."""

import json
import math
from dataclasses import replace

import pytest
import torch

import training.fit.train as train_module
from training.fit.config import TrainConfig
from training.fit.data import load_splits, write_synthetic_dataset
from training.fit.train import train
from training.net.checkpoint import load_checkpoint
from training.net.config import ModelConfig

EPOCHS, STOPPED_AFTER = 6, 3
TIMINGS = ("seconds", "samples_per_s", "wall_s")  # the clock's, not the run's


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data"), runs=20, steps_per_run=16)


def _config(**changes) -> TrainConfig:
    """Our recipe (standardised (v, omega) targets, folded into fc3 when saved), small."""
    return TrainConfig(
        **{"model": ModelConfig("baseline"), "batch_size": 32, "max_epochs": EPOCHS, **changes}
    )


def _train(config, dataset, out):
    return train(config, dataset.path, out, progress=False, log=lambda _: None)


def _worse_after(monkeypatch, epoch: int) -> None:
    """Score every epoch after `epoch` 1 worse on validation, so the best stays at or before it
    (the val loss and the history record the shifted value, in both runs alike)."""
    now = {}
    train_epoch, validate = train_module._train_epoch, train_module._validate

    def counted(*args):
        now["epoch"] = args[7]
        return train_epoch(*args)

    def shifted(*args):
        loss, scores = validate(*args)
        return loss + (now["epoch"] > epoch), scores

    monkeypatch.setattr(train_module, "_train_epoch", counted)
    monkeypatch.setattr(train_module, "_validate", shifted)


def _interrupted(monkeypatch, config, dataset, out, how: str):
    """Train into `out`, stopped after epoch STOPPED_AFTER by `how`, then rerun the command."""
    if how == "extended":  # a finished shorter run, extended by a larger --max-epochs
        _train(replace(config, max_epochs=STOPPED_AFTER), dataset, out)
        return _train(config, dataset, out)
    with monkeypatch.context() as patch:
        if how == "killed_between_epochs":  # after the epoch's checkpoint was written
            save, saved = train_module.save_checkpoint, []

            def save_then_stop(*args, **kwargs):
                save(*args, **kwargs)
                saved.append(True)
                if len(saved) == STOPPED_AFTER:
                    raise KeyboardInterrupt

            patch.setattr(train_module, "save_checkpoint", save_then_stop)
        else:  # Ctrl-C at the 3rd batch of the next epoch, its first 2 Adam steps taken
            assert how == "ctrl_c_mid_epoch"
            train_split = load_splits(dataset, goal=False, target=config.target)["train"]
            at = STOPPED_AFTER * math.ceil(len(train_split) / config.batch_size) + 3
            step, steps = train_module.train_step, []

            def step_then_stop(*args, **kwargs):
                steps.append(True)
                if len(steps) == at:
                    raise KeyboardInterrupt
                return step(*args, **kwargs)

            patch.setattr(train_module, "train_step", step_then_stop)
        with pytest.raises(KeyboardInterrupt):
            _train(config, dataset, out)
    left = load_checkpoint(out / "checkpoint.safetensors").info
    assert len(left["history"]) == STOPPED_AFTER and left["stopped"] is None
    return _train(config, dataset, out)


def _untimed(history):
    return [{k: v for k, v in record.items() if k not in TIMINGS} for record in history]


def _assert_same_run(straight, resumed):
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    for part in ("model", "last", "rng"):
        mine, theirs = getattr(a, part), getattr(b, part)
        assert mine.keys() == theirs.keys(), part
        for key, value in mine.items():
            assert value.dtype == theirs[key].dtype and torch.equal(value, theirs[key]), (
                f"{part}/{key} differs by {(value.double() - theirs[key].double()).abs().max()}"
            )
    assert a.optimizer["param_groups"] == b.optimizer["param_groups"]
    assert a.optimizer["state"].keys() == b.optimizer["state"].keys()
    for index, values in a.optimizer["state"].items():
        assert values.keys() == b.optimizer["state"][index].keys()
        for name, value in values.items():
            assert torch.equal(value, b.optimizer["state"][index][name]), f"optim/{index}/{name}"
    for key in ("best_epoch", "best_val_loss", "stopped", "target_scale", "control_fit"):
        assert a.info[key] == b.info[key], key
    assert _untimed(a.info["history"]) == _untimed(b.info["history"])
    metrics = [json.loads((p.parent / "metrics.json").read_text()) for p in (straight, resumed)]
    assert metrics[0]["splits"] == metrics[1]["splits"]  # the report, of the best weights
    return a.info


HOW = ("killed_between_epochs", "ctrl_c_mid_epoch", "extended")


@pytest.mark.parametrize("how", HOW)
def test_a_resumed_run_whose_best_epoch_comes_after_the_interruption_ends_identically(
    tmp_path, dataset, monkeypatch, how
):
    # "extended" changes --max-epochs, which a cosine schedule's rate depends on: constant there
    config = _config(schedule="constant") if how == "extended" else _config()
    straight = _train(config, dataset, tmp_path / "a")
    resumed = _interrupted(monkeypatch, config, dataset, tmp_path / "b", how)
    info = _assert_same_run(straight, resumed)
    # a best was kept at the interruption and replaced by a later epoch after the resume
    assert info["best_epoch"] > STOPPED_AFTER
    history = [record["val_loss"] for record in info["history"]]
    assert min(history[:STOPPED_AFTER]) > min(history)


@pytest.mark.parametrize("how", HOW)
def test_a_resumed_run_whose_best_epoch_came_before_the_interruption_keeps_it_identically(
    tmp_path, dataset, monkeypatch, how
):
    config = _config(schedule="constant") if how == "extended" else _config()
    _worse_after(monkeypatch, epoch=2)
    straight = _train(config, dataset, tmp_path / "a")
    resumed = _interrupted(monkeypatch, config, dataset, tmp_path / "b", how)
    info = _assert_same_run(straight, resumed)
    assert info["best_epoch"] <= STOPPED_AFTER
