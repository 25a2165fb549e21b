"""The training loop: imitation learning of the expert's wheel speeds (docs/PAPER.md, "Networks").

Adam on reshuffled batches, with the recipe's learning-rate schedule and target scale
(`TrainConfig`: the paper's, exact, or ours), early stopping on the validation loss that
restores a *copy* of the best weights (the original kept a reference, so restored the last
epoch's). The run folder (docs/TRAINING.md) holds config.json, checkpoint.safetensors
(resumable: rerun the same command), metrics.json, README.md and figures/.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from marxbot_mj.data.output import claim
from marxbot_mj.episode.rules import EpisodeConfig
from training.fit.augment import augment_batch
from training.fit.config import TrainConfig
from training.fit.control_fit import fitted_labels
from training.fit.data import channel_stats, load_splits, open_dataset
from training.fit.refit import refit_control_head, refit_is_asked
from training.fit.run_folder import (
    RUN_FORMAT,
    TRAINING_RUN,
    TrainingError,
    check_resumable,
    dataset_identity,
    is_finished,
)
from training.fit.run_report import report, report_is_current
from training.fit.step import (
    adam,
    keep_freed_memory,
    learning_rate,
    loss_function,
    near_goal_weights,
    resolve_device,
    train_step,
    with_pose_loss,
    with_sample_weights,
)
from training.fit.targets import TargetScale
from training.net.build import build_model, parameter_count
from training.net.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from training.net.scan_net import SCAN_SIZE


def _rng_state(generator: torch.Generator) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state(), "shuffle": generator.get_state()}
    if generator.device.type == "cuda":  # dropout masks come from the CUDA generator there
        state["cuda"] = torch.cuda.get_rng_state(generator.device)
    return state


def _clone_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    # A copy, not references: the original's early stopping kept references and so "restored"
    # the last epoch's weights.
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


MIN_STEPS_PER_EPOCH = 10


def _fresh_state() -> dict[str, Any]:
    """What a run's checkpoint records of its progress, before its first epoch."""
    state = {"history": [], "best_epoch": 0, "best_val_loss": math.inf, "stopped": None}
    state["control_fit"] = None  # a pose network's refitted control head: its record
    return state


def _resume(ckpt_file: Path, config: TrainConfig, identity: str, model, optimizer, shuffle, device):
    """Load a run's checkpoint into `model`, `optimizer` and the random generators, for the
    next epoch; return its (state, target scale, best weights)."""
    out = ckpt_file.parent
    ckpt = load_checkpoint(ckpt_file)
    check_resumable(ckpt.info, config, identity, out)
    state = {k: ckpt.info.get(k, default) for k, default in _fresh_state().items()}
    if state["control_fit"] and not config.control_epochs:
        raise CheckpointError(
            f"{out} holds a run whose control head was refitted on the true poses "
            f"({state['control_fit']['epochs']} epochs); the jointly trained head was "
            "not kept, so --control-epochs 0 cannot bring it back: train into another "
            "--out, or pass --overwrite"
        )
    scale = TargetScale(config.normalise, state=ckpt.info["target_scale"])
    best = ckpt.model
    model.load_state_dict(ckpt.last)
    if ckpt.optimizer is not None:
        optimizer.load_state_dict(ckpt.optimizer)
    torch.set_rng_state(ckpt.rng["torch"])
    if "cuda" in ckpt.rng and device.type == "cuda":
        torch.cuda.set_rng_state(ckpt.rng["cuda"], device)
    shuffle.set_state(ckpt.rng["shuffle"])
    if not is_finished(state, config):
        state["stopped"] = None  # resumed with a larger --max-epochs
        state["control_fit"] = None
    return state, scale, best


def _run_info(config: TrainConfig, dirs, datasets, identity, splits, scale, init_from, model):
    """What the run's config.json and checkpoint record of how it was made."""
    return {
        "model": config.model.to_dict(),
        "train": config.to_dict(),
        "dataset": {
            "path": str(Path(dirs[0]).resolve()),
            "paths": [str(Path(d).resolve()) for d in dirs],
            "identity": identity,
            "task": datasets[0].config.get("task"),
            "station": datasets[0].config.get("station"),
            "episode": {
                k: datasets[0].config[k]
                for k in EpisodeConfig.__dataclass_fields__
                if k in datasets[0].config
            },
            "config": datasets[0].config,  # what made the (first) dataset: runs, seed, ...
        },
        "normalisation": {
            "input": "BatchNorm1d(4) over channels R, G, B, distance (m); its running "
            "statistics are model/norm.* in the weights",
            "train_channels": channel_stats(splits["train"]),
            "target": f"{config.target}, trained as {config.normalise}; the saved network's "
            "last layer outputs wheel speeds (m/s)",
        },
        "target_scale": scale.state(),
        "init_from": None if init_from is None else str(init_from),
        "parameters": parameter_count(model),
        "versions": {"torch": torch.__version__, "python": sys.version.split()[0]},
    }


def _training_targets(config: TrainConfig, splits, train_data, scale, loss_fn):
    """The training split's targets as the loss reads them (the scaled command, then the
    station's true pose for a pose network, then each sample's weight), and that loss."""
    pose = config.model.estimates_pose
    train_loss_fn = with_pose_loss(loss_fn, config.pose_weight) if pose else loss_fn
    chunk = getattr(config.model, "chunk", 1)  # commands per sample (training.net.chunk_net)
    z_train = scale.to_z(train_data.command_targets(chunk))
    if pose:  # the station's true pose, after the command, for the pose loss
        z_train = torch.cat([z_train, train_data.station.to(z_train)], 1)
    if config.near_goal_weight != 1:
        weights = near_goal_weights(splits["train"].position_error, config.near_goal_weight)
        z_train = torch.cat([z_train, weights.to(z_train)], 1)
        train_loss_fn = with_sample_weights(train_loss_fn, 2 * chunk)
    z_train = z_train.contiguous()
    return z_train, train_loss_fn


def _train_epoch(model, optimizer, loss_fn, data, z_target, shuffle, config, epoch, bar):
    """One pass of Adam steps over the reshuffled training split, the learning rate on the
    recipe's schedule; returns (mean batch loss per sample, samples)."""
    steps_per_epoch = math.ceil(len(data) / config.batch_size)
    total_steps = steps_per_epoch * config.max_epochs
    model.train()
    started, total, seen = time.perf_counter(), 0.0, 0
    step = (epoch - 1) * steps_per_epoch
    augment = config.augment.perturbed()
    uniform = config.augment.perturbation_levels == "uniform"  # levels drawn per sample
    for scan, goal, target in data.batches(config.batch_size, shuffle, z_target):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step, total_steps)
        scan = augment_batch(scan, augment, shuffle, uniform)  # as it was without --ray-dropout...
        turns = None
        if config.turn_scans:  # a fresh heading per sample and epoch, from the seed
            turns = torch.randint(SCAN_SIZE, (len(scan),), generator=shuffle, device=scan.device)
        loss = train_step(model, optimizer, loss_fn, scan, goal, target, turns)
        step += 1
        if not math.isfinite(loss):
            batch = step - (epoch - 1) * steps_per_epoch
            rate = optimizer.param_groups[0]["lr"]
            raise TrainingError(
                f"the loss became {loss} at epoch {epoch}, batch {batch} of "
                f"{steps_per_epoch} (learning rate {rate:.3g}): the learning rate is "
                "likely too high, or the data hold non-finite values; the checkpoint of "
                "the last finished epoch is kept"
            )
        total += loss * len(target)
        seen += len(target)
        rate = seen / (time.perf_counter() - started)
        bar.set_postfix_str(f"epoch {epoch} batch loss {loss:.3e} {rate:,.0f} samples/s")
    return total / seen, seen


def _stop_reason(state: dict, config: TrainConfig, until) -> str | None:
    """Why the run stops after its last recorded epoch, or None to go on."""
    epoch = len(state["history"])
    if until is not None and until(state["history"][-1]):
        return "target_reached"
    if epoch - state["best_epoch"] >= config.patience:
        return "early_stopping"
    if epoch >= config.max_epochs:
        return "max_epochs"
    return None


def _warn_if_few_steps(samples: int, batch_size: int, log) -> None:
    steps_per_epoch = math.ceil(samples / batch_size)
    if steps_per_epoch < MIN_STEPS_PER_EPOCH:
        log(
            f"warning: an epoch is only {steps_per_epoch} optimiser steps (batch "
            f"{batch_size}, {samples} training samples); networks trained so are "
            "under-trained in any sensible number of epochs: use a smaller --batch-size "
            "(--recipe ours) or more data"
        )


def train(
    config: TrainConfig,
    data_dir: str | Path | list[str | Path],
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    **options: Any,
) -> Path:
    """Train (or resume) a run in `out_dir` on one dataset or several (aggregated); return the
    checkpoint's path. The folder is claimed and locked while written (`data.output`): a second
    `train` of the same folder is refused. Options: see `_train`."""
    with claim(out_dir, TRAINING_RUN, overwrite=overwrite) as output:
        checkpoint = _train(config, data_dir, out_dir, **options)
        output.finish()
    return checkpoint


def _train(
    config: TrainConfig,
    data_dir: str | Path | list[str | Path],
    out_dir: str | Path,
    *,
    progress: bool = True,
    init_from: str | Path | None = None,
    until: Callable[[dict[str, Any]], bool] | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Train (or resume) a run in the claimed `out_dir` (`--overwrite` emptied it of the earlier
    run) on one dataset or several; return the checkpoint's path. `init_from`: a checkpoint
    whose best weights start a new run (a warm start, as DAgger rounds may use).
    `until(epoch_record)`: stop once it returns True (the benchmark stops at the paper's R²);
    each record has `wall_s`, seconds since train() began."""
    began = time.perf_counter()
    out = Path(out_dir)
    device = resolve_device(config.device)
    dirs = data_dir if isinstance(data_dir, list | tuple) else [data_dir]
    datasets = [open_dataset(d) for d in dirs]
    pose = config.model.estimates_pose
    splits = load_splits(
        datasets, goal=config.model.goal_conditioned, target=config.target, station=pose,
        history=getattr(config.model, "history", 1),  # scans per sample (training.net.history_net)
    )  # fmt: skip
    identity = dataset_identity(datasets)
    ckpt_file = out / "checkpoint.safetensors"
    if device.type == "cpu":
        keep_freed_memory()
    _warn_if_few_steps(len(splits["train"]), config.batch_size, log)
    scale = TargetScale(config.normalise, splits["train"].target)
    cuda = [torch.cuda.current_device()] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):  # leaves the caller's random state as it was
        torch.manual_seed(config.seed)  # initial weights and dropout masks
        model = build_model(config.model).to(device)
        log(f"{config.model.name}: {parameter_count(model):,} parameters")
        shuffle = torch.Generator(device=device).manual_seed(config.seed + 1)
        optimizer = adam(model, config.lr)
        state = _fresh_state()
        best = scale.folded(_clone_state(model))
        if ckpt_file.exists():
            state, scale, best = _resume(
                ckpt_file, config, identity, model, optimizer, shuffle, device
            )
            log(f"resuming {out} after epoch {len(state['history'])}")
        elif init_from is not None:
            model.load_state_dict(scale.unfolded(load_checkpoint(init_from).model))
            log(f"warm start from {init_from}")
        out.mkdir(parents=True, exist_ok=True)
        info = _run_info(config, dirs, datasets, identity, splits, scale, init_from, model)
        config_text = {**info, "format": RUN_FORMAT, "data_dir": [str(d) for d in dirs]}
        (out / "config.json").write_text(json.dumps(config_text, indent=2))
        loss_fn = loss_function(config.loss)
        train_data = splits["train"].to(device)
        val_data = splits["validation"].to(device)
        z_train, train_loss_fn = _training_targets(config, splits, train_data, scale, loss_fn)
        chunk = getattr(config.model, "chunk", 1)
        z_val = scale.to_z(val_data.command_targets(chunk)).contiguous()
        bar = tqdm(
            total=config.max_epochs,
            initial=len(state["history"]),
            unit="epoch",
            desc=f"train {config.model.name}",
            disable=not progress,
            dynamic_ncols=True,
        )
        while state["stopped"] is None:
            epoch = len(state["history"]) + 1
            started = time.perf_counter()
            mean_loss, seen = _train_epoch(
                model, optimizer, train_loss_fn, train_data, z_train, shuffle, config, epoch, bar
            )
            val_loss, scores = _validate(model, val_data, z_val, scale, loss_fn, config)
            seconds = time.perf_counter() - started
            state["history"].append(
                {
                    "epoch": epoch,
                    "train_loss": mean_loss,
                    "val_loss": val_loss,
                    **scores,
                    "seconds": seconds,
                    "samples_per_s": seen / seconds,
                    "lr": optimizer.param_groups[0]["lr"],
                    "wall_s": time.perf_counter() - began,
                }
            )
            if val_loss < state["best_val_loss"]:
                state["best_val_loss"], state["best_epoch"] = val_loss, epoch
                best = scale.folded(_clone_state(model))
            state["stopped"] = _stop_reason(state, config, until)
            save_checkpoint(
                ckpt_file,
                {**info, **state},
                best,
                last=model.state_dict(),
                optimizer=optimizer.state_dict(),
                rng=_rng_state(shuffle),
            )
            bar.update(1)
            bar.set_postfix_str(
                f"epoch {epoch} train {mean_loss:.3e} val {val_loss:.3e} "
                f"best {state['best_val_loss']:.3e}@{state['best_epoch']} "
                f"{seen / seconds:,.0f} samples/s"
            )
        bar.close()
        last = _clone_state(model)
        model.load_state_dict(best)  # the best epoch's weights, copied, outputting wheel speeds
        if refit_is_asked(config, state):
            log(
                f"fitting the control head {config.control_epochs} epochs on the true poses, "
                f"to {fitted_labels(config.control_expert)}"
            )
            task = datasets[0].config.get("task")
            state["control_fit"] = refit_control_head(
                model, config, splits, (train_data, z_train), (val_data, z_val), scale, task,
                validate=lambda: _validate(model, val_data, z_val, scale, loss_fn, config),
            )  # fmt: skip
            best = scale.folded(_clone_state(model))
            save_checkpoint(
                ckpt_file,
                {**info, **state},
                best,
                last=last,
                optimizer=optimizer.state_dict(),
                rng=_rng_state(shuffle),
            )
            model.load_state_dict(best)
        log(
            f"stopped ({state['stopped']}) after epoch {len(state['history'])}; best epoch "
            f"{state['best_epoch']}, validation loss {state['best_val_loss']:.4e}"
        )
        if report_is_current(out, ckpt_file):  # an epoch or a refit would have changed it
            log(f"{out} was finished before: its metrics.json, README.md and figures are kept")
        else:
            loss = loss_function(config.loss)
            report(model, splits, config, state, out, loss, checkpoint=ckpt_file, log=log)
    return ckpt_file


@torch.inference_mode()
def _validate(model, data, z_target, scale: TargetScale, loss_fn, config: TrainConfig):
    """Validation loss of the command (in the trained scale), the R² scores of the wheel-speed
    predictions and, where the network estimates the station's pose, that estimate's median
    position error (m)."""
    from training.fit.metrics import regression_metrics

    model.eval()
    parts = [
        model.forward_parts(scan, goal) for scan, goal, _ in data.batches(config.batch_size * 16)
    ]
    z = torch.cat([speeds for speeds, _ in parts])
    loss = float(loss_fn(z, z_target))  # all of a chunking network's commands; R²: this step's
    now = scale.to_wheels(z[:, :2].contiguous())
    metrics = regression_metrics(now.cpu().numpy(), data.target.cpu().numpy())
    scores = {
        f"val_{key}_{quantity.split('_')[0]}": metrics[quantity][key]
        for quantity in ("linear_velocity", "angular_velocity")
        for key in ("r2", "r2_original")
    }
    if parts[0][1] is not None:
        station = torch.cat([estimate for _, estimate in parts])
        error = (station[:, :2] - data.station[:, :2].to(station)).norm(dim=1)
        scores["val_station_position_error_m"] = float(error.median())
    return loss, scores


__all__ = [
    "train",
    "train_step",
    "learning_rate",
    "keep_freed_memory",
    "resolve_device",
    "loss_function",
    "with_pose_loss",
    "TrainingError",
]
