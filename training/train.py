"""`marxbot-mj train`: imitation learning of the expert's wheel speeds (REFERENCE.md, "Networks").

Adam, batch 2**14 reshuffled every epoch, early stopping on the validation loss that restores a
*copy* of the best weights (the original kept a reference, so restored the last epoch's). The
run folder (docs/TRAINING.md) holds config.json, checkpoint.safetensors (resumable: rerun the
same command), metrics.json, README.md and figures/.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from tqdm import tqdm

from training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from training.data import TARGETS, DataError, channel_stats, load_splits, open_dataset
from training.figures import plot_loss_curves, plot_scatter
from training.metrics import DEFINITIONS, evaluate, format_table
from training.models import PRESETS, ModelConfig, build_model, parameter_count

LOSSES = ("mse", "smooth_l1")
DEVICES = ("auto", "cpu", "cuda")
# Fields that may differ when a run is resumed (a longer run, another machine).
RESUMABLE_CHANGES = ("max_epochs", "device")


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: str = "mse"  # paper: MSE (Smooth L1 in its experiment 2)
    lr: float = 1e-3  # paper: Adam, lr 1e-3
    batch_size: int = 16384  # paper: 2**14, reshuffled every epoch
    max_epochs: int = 500  # paper
    patience: int = 20  # paper: stop after 20 epochs without validation improvement
    seed: int = 0
    target: str = "applied_command"  # the clamped speeds the motors got; or "expert_command"
    device: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.model, ModelConfig):
            raise ValueError("model must be a ModelConfig")
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}; choose one of {LOSSES}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        for name in ("batch_size", "max_epochs", "patience"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.target not in TARGETS:
            raise ValueError(f"unknown target {self.target!r}; choose one of {TARGETS}")
        if self.device not in DEVICES:
            raise ValueError(f"unknown device {self.device!r}; choose one of {DEVICES}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown train config keys {sorted(unknown)}")
        model = ModelConfig.from_dict(data.pop("model", {}))
        return cls(model=model, **data)


def loss_function(name: str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    # Smooth L1 with torch's default beta = 1 m/s, as the original; for wheel speeds of at most
    # 0.3 m/s it is half the MSE, so its loss values are not comparable to MSE runs'.
    return {"mse": F.mse_loss, "smooth_l1": F.smooth_l1_loss}[name]


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda, but torch sees no CUDA device; use --device cpu or auto")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def keep_freed_memory() -> bool:
    """Ask glibc to reuse freed memory instead of returning it to the OS at every free.

    Training allocates and frees hundreds of MB of activations per step; by default glibc maps
    each from the OS afresh and the kernel then zeroes every page on first touch, which cost the
    eager loop more than half its time on the 2-core CPU (docs/TRAINING.md, "Speed"). Changes
    process-wide allocator settings; a no-op where the C library is not glibc.
    """
    if platform.system() != "Linux" or not platform.libc_ver()[0] == "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_max = -1, -4  # from malloc.h
    return bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold, 2**30))


def train_step(model, optimizer, loss_fn, scan, goal, target) -> float:
    """One Adam step on one batch; returns the batch's loss. (The benchmark times this.)"""
    optimizer.zero_grad(set_to_none=True)
    loss = loss_fn(model(scan, goal), target)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def _rng_state(generator: torch.Generator) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state(), "shuffle": generator.get_state()}
    if generator.device.type == "cuda":  # dropout masks come from the CUDA generator there
        state["cuda"] = torch.cuda.get_rng_state(generator.device)
    return state


def _clone_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    # A copy, not references: the original's early stopping kept references and so "restored"
    # the last epoch's weights.
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _check_resumable(info: dict[str, Any], config: TrainConfig, identity: str, out: Path) -> None:
    stored = TrainConfig.from_dict(info["train"])
    if stored.model != config.model:
        raise CheckpointError(
            f"{out} holds a checkpoint of the {stored.model.name} network; this run asks for "
            f"{config.model.name}: pass another --out, or the same --arch/--dropout to resume it"
        )
    fixed = {k: v for k, v in stored.to_dict().items() if k not in RESUMABLE_CHANGES}
    asked = {k: v for k, v in config.to_dict().items() if k not in RESUMABLE_CHANGES}
    if fixed != asked:
        diff = sorted(k for k in fixed if fixed[k] != asked[k])
        raise CheckpointError(
            f"{out} holds a run trained with other settings ({', '.join(diff)}); pass another "
            "--out, or the same settings to resume it"
        )
    if info["dataset"]["identity"] != identity:
        raise CheckpointError(
            f"{out} was trained on the dataset at {info['dataset']['path']} "
            f"(identity {info['dataset']['identity']}), not this one (identity {identity}); "
            "pass another --out, or that --data to resume it"
        )


def train(
    config: TrainConfig,
    data_dir: str | Path,
    out_dir: str | Path,
    *,
    progress: bool = True,
    overwrite: bool = False,
    log: Callable[[str], None] = print,
) -> Path:
    """Train (or resume) a run in `out_dir`; returns the checkpoint's path."""
    out = Path(out_dir)
    device = resolve_device(config.device)
    dataset = open_dataset(data_dir)
    splits = load_splits(dataset, goal=config.model.goal_conditioned, target=config.target)
    identity = dataset.identity
    ckpt_file = out / "checkpoint.safetensors"
    if device.type == "cpu":
        keep_freed_memory()
    cuda = [torch.cuda.current_device()] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):  # leaves the caller's random state as it was
        torch.manual_seed(config.seed)  # initial weights and dropout masks
        model = build_model(config.model).to(device)
        log(f"{config.model.name}: {parameter_count(model):,} parameters")
        shuffle = torch.Generator(device=device).manual_seed(config.seed + 1)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        state = {"history": [], "best_epoch": 0, "best_val_loss": math.inf, "stopped": None}
        best = _clone_state(model)
        if ckpt_file.exists() and not overwrite:
            ckpt = load_checkpoint(ckpt_file)
            _check_resumable(ckpt.info, config, identity, out)
            state = {k: ckpt.info[k] for k in state}
            best = ckpt.model
            model.load_state_dict(ckpt.last)
            if ckpt.optimizer is not None:
                optimizer.load_state_dict(ckpt.optimizer)
            torch.set_rng_state(ckpt.rng["torch"])
            if "cuda" in ckpt.rng and device.type == "cuda":
                torch.cuda.set_rng_state(ckpt.rng["cuda"], device)
            shuffle.set_state(ckpt.rng["shuffle"])
            if state["stopped"] == "max_epochs" and len(state["history"]) < config.max_epochs:
                state["stopped"] = None  # resumed with a larger --max-epochs
            log(f"resuming {out} after epoch {len(state['history'])}")
        out.mkdir(parents=True, exist_ok=True)
        info = {
            "model": config.model.to_dict(),
            "train": config.to_dict(),
            "dataset": {
                "path": str(Path(data_dir).resolve()),
                "identity": identity,
                "task": dataset.config.get("task"),
                "station": dataset.config.get("station"),
            },
            "normalisation": {
                "input": "BatchNorm1d(4) over channels R, G, B, distance (m); its running "
                "statistics are model/norm.* in the weights",
                "train_channels": channel_stats(splits["train"]),
                "target": f"{config.target}, m/s, not normalised",
            },
            "parameters": parameter_count(model),
            "versions": {"torch": torch.__version__, "python": sys.version.split()[0]},
        }
        (out / "config.json").write_text(json.dumps({**info, "data_dir": str(data_dir)}, indent=2))
        loss_fn = loss_function(config.loss)
        train_data = splits["train"].to(device)
        val_data = splits["validation"].to(device)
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
            model.train()
            started, total, seen = time.perf_counter(), 0.0, 0
            for scan, goal, target in train_data.batches(config.batch_size, shuffle):
                loss = train_step(model, optimizer, loss_fn, scan, goal, target)
                total += loss * len(target)
                seen += len(target)
                rate = seen / (time.perf_counter() - started)
                bar.set_postfix_str(f"epoch {epoch} batch loss {loss:.3e} {rate:,.0f} samples/s")
            seconds = time.perf_counter() - started
            val_loss = _mean_loss(model, val_data, loss_fn, config.batch_size)
            state["history"].append(
                {
                    "epoch": epoch,
                    "train_loss": total / seen,
                    "val_loss": val_loss,
                    "seconds": seconds,
                    "samples_per_s": seen / seconds,
                }
            )
            if val_loss < state["best_val_loss"]:
                state["best_val_loss"], state["best_epoch"] = val_loss, epoch
                best = _clone_state(model)
            if epoch - state["best_epoch"] >= config.patience:
                state["stopped"] = "early_stopping"
            elif epoch >= config.max_epochs:
                state["stopped"] = "max_epochs"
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
                f"epoch {epoch} train {total / seen:.3e} val {val_loss:.3e} "
                f"best {state['best_val_loss']:.3e}@{state['best_epoch']} "
                f"{seen / seconds:,.0f} samples/s"
            )
        bar.close()
        model.load_state_dict(best)  # the best epoch's weights, copied
        log(
            f"stopped ({state['stopped']}) after epoch {len(state['history'])}; best epoch "
            f"{state['best_epoch']}, validation loss {state['best_val_loss']:.4e}"
        )
        report(model, splits, config, state, out, log=log)
    return ckpt_file


@torch.inference_mode()
def _mean_loss(model, data, loss_fn, batch_size: int) -> float:
    model.eval()
    total = 0.0
    for scan, goal, target in data.batches(batch_size):
        total += float(loss_fn(model(scan, goal), target)) * len(target)
    return total / len(data)


def report(
    model,
    splits,
    config: TrainConfig,
    state: dict[str, Any],
    out: Path,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """metrics.json, figures/ and README.md of a finished run; prints the metrics table."""
    metrics, predictions = evaluate(model, splits, loss_function(config.loss), config.batch_size)
    document = {
        "model": config.model.name,
        "loss_function": config.loss,
        "best_epoch": state["best_epoch"],
        "epochs": len(state["history"]),
        "stopped": state["stopped"],
        "definitions": DEFINITIONS,
        "splits": metrics,
    }
    (out / "metrics.json").write_text(json.dumps(document, indent=2))
    figures = [
        plot_loss_curves(state["history"], out / "figures" / "loss_curves.png", state["best_epoch"])
    ]
    for split in ("validation", "test"):
        if split in predictions:
            figures.append(
                plot_scatter(
                    predictions[split].numpy(),
                    splits[split].target.numpy(),
                    out / "figures" / f"scatter_{split}.png",
                    split,
                )
            )
    table = format_table(metrics)
    log(table)
    (out / "README.md").write_text(
        f"# Training run: {config.model.name}, {config.loss}\n\n"
        f"Stopped ({state['stopped']}) after {len(state['history'])} epochs; best epoch "
        f"{state['best_epoch']} (validation loss {state['best_val_loss']:.4e}), whose weights "
        "are `model/*` in checkpoint.safetensors.\n\n```\n"
        + table
        + "\n```\n\n"
        + "".join(f"![{p.stem}](figures/{p.name})\n" for p in figures)
    )
    return document


def _dropout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1) (the paper used 0.5), got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `marxbot-mj train`."""
    parser.add_argument("--data", required=True, help="dataset folder (marxbot-mj generate --out)")
    parser.add_argument(
        "--arch",
        required=True,
        choices=["baseline", "maxpool", "task2"],
        help="task2: max pooling with the goal pose joining fc1 (dropout 0.5)",
    )
    parser.add_argument(
        "--dropout",
        type=_dropout,
        default=None,
        help="after fc1 and fc2; the paper: 0.5 (default 0, task2 0.5)",
    )
    parser.add_argument("--loss", choices=LOSSES, default="mse")
    parser.add_argument("--out", required=True, help="run folder; an unfinished run is resumed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", choices=DEVICES, default="auto")
    parser.add_argument("--max-epochs", type=int, default=TrainConfig.max_epochs)
    parser.add_argument("--patience", type=int, default=TrainConfig.patience)
    parser.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=TrainConfig.lr)
    parser.add_argument("--target", choices=TARGETS, default=TrainConfig.target)
    parser.add_argument("--overwrite", action="store_true", help="start afresh, not resume")
    parser.add_argument("--no-progress", action="store_true")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    model = PRESETS["task2"] if args.arch == "task2" else ModelConfig(args.arch)
    if args.dropout is not None:
        model = replace(model, dropout=args.dropout)
    return TrainConfig(
        model=model,
        loss=args.loss,
        lr=args.lr,
        batch_size=args.batch_size,
        max_epochs=args.max_epochs,
        patience=args.patience,
        seed=args.seed,
        target=args.target,
        device=args.device,
    )


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    path = train(
        config, args.data, args.out, progress=not args.no_progress, overwrite=args.overwrite
    )
    print(f"checkpoint: {path}")
    return 0


__all__ = [
    "TrainConfig",
    "train",
    "add_arguments",
    "main",
    "config_from_args",
    "DataError",
    "CheckpointError",
    "keep_freed_memory",
    "resolve_device",
    "loss_function",
    "report",
]
