"""Self-describing checkpoints: one safetensors file, loaded without unpickling any code.

`OUT/checkpoint.safetensors` holds tensors under prefixes

    model/<name>       the best epoch's weights and BatchNorm statistics (what evaluation uses)
    last/<name>        the last epoch's weights, to resume from
    optim/<i>/<name>   Adam's state for parameter i (exp_avg, exp_avg_sq, step)
    rng/<name>         the global torch RNG (dropout) and the shuffling generator, to resume exactly

and, in the header's metadata, `info`: a JSON object with the format and version, the model and
training configs, the dataset (path and identity hash), the input normalisation, the loss
history, the best epoch and its validation loss, and the optimizer's hyper-parameters; and
`sha256` over the info and all tensor bytes, so a damaged or edited file is refused rather
than half-loaded (or run on a task it was not trained for). Writes go
to a temporary file that is renamed over the old one, so an interrupted save leaves the previous
checkpoint intact. Layout documented in docs/TRAINING.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save as safetensors_save

from marxbot_mj.data.commit import write_atomic
from training.net.build import build_model
from training.net.config import ModelConfig

FORMAT = "marxbot-mj-checkpoint"
VERSION = 2  # 2: the checksum covers the info (configs, dataset, history) too
FILE_NAME = "checkpoint.safetensors"


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or does not fit the request."""


@dataclass
class Checkpoint:
    path: Path
    info: dict[str, Any]
    model: dict[str, torch.Tensor]  # best weights
    last: dict[str, torch.Tensor]  # last epoch's weights (empty if not saved)
    optimizer: dict[str, Any] | None  # a torch optimizer state_dict
    rng: dict[str, torch.Tensor]

    @property
    def model_config(self) -> ModelConfig:
        return ModelConfig.from_dict(self.info["model"])


def checkpoint_path(path: str | Path) -> Path:
    """A run folder or the file itself -> the file."""
    path = Path(path)
    return path / FILE_NAME if path.is_dir() or path.suffix != ".safetensors" else path


def _digest(tensors: dict[str, torch.Tensor], info: str) -> str:
    """SHA-256 over the info JSON and every tensor's name and bytes: editing either breaks it."""
    sha = hashlib.sha256(info.encode())
    for name in sorted(tensors):
        sha.update(name.encode())
        sha.update(tensors[name].reshape(-1).view(torch.uint8).numpy().tobytes())
    return sha.hexdigest()


def _optimizer_tensors(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, scalars = {}, {}
    for index, values in state["state"].items():
        for name, value in values.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim/{index}/{name}"] = value
            else:
                scalars[f"{index}/{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def save_checkpoint(
    path: str | Path,
    info: dict[str, Any],
    model: dict[str, torch.Tensor],
    *,
    last: dict[str, torch.Tensor] | None = None,
    optimizer: dict[str, Any] | None = None,
    rng: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write atomically; `model` is the state_dict evaluation should use. Returns the path."""
    path = checkpoint_path(path)
    tensors = {f"model/{k}": v for k, v in model.items()}
    tensors.update({f"last/{k}": v for k, v in (last or {}).items()})
    tensors.update({f"rng/{k}": v for k, v in (rng or {}).items()})
    info = {**info, "format": FORMAT, "version": VERSION, "optimizer": None}
    if optimizer is not None:
        optim_tensors, info["optimizer"] = _optimizer_tensors(optimizer)
        tensors.update(optim_tensors)
    tensors = {k: v.detach().to("cpu", copy=True).contiguous() for k, v in tensors.items()}
    text = json.dumps(info, default=str)
    metadata = {"info": text, "sha256": _digest(tensors, text)}
    blob = safetensors_save(tensors, metadata=metadata)
    write_atomic(path, blob)  # readers see the old file or the new one, never a mix
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    given = Path(path)
    if given.is_file() and given.suffix != ".safetensors":
        raise CheckpointError(
            f"{given} is a file, not a training run: pass the folder `marxbot-mj train --out DIR` "
            "wrote (or its checkpoint.safetensors), or a released one under models/"
        )
    path = checkpoint_path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no checkpoint at {path}; train one with `marxbot-mj train --out {path.parent}`"
        )
    try:
        with safe_open(str(path), framework="pt") as file:
            metadata = file.metadata() or {}
            tensors = {name: file.get_tensor(name) for name in file.keys()}  # noqa: SIM118
    except Exception as error:  # safetensors raises several types for a damaged file
        raise CheckpointError(
            f"{path} is damaged or not a checkpoint ({error}); retrain or restore it"
        ) from None
    try:
        info = json.loads(metadata["info"])
    except (KeyError, json.JSONDecodeError):
        raise CheckpointError(
            f"{path} is a safetensors file but not a marxbot-mj checkpoint"
        ) from None
    if info.get("format") != FORMAT:
        raise CheckpointError(f"{path} is a safetensors file but not a marxbot-mj checkpoint")
    if info.get("version") != VERSION:
        raise CheckpointError(
            f"{path} is checkpoint format version {info.get('version')}; this code reads {VERSION}"
        )
    if metadata.get("sha256") != _digest(tensors, metadata["info"]):
        raise CheckpointError(
            f"{path} is damaged or was edited (its weights or metadata fail their checksum); "
            "retrain it or restore the file"
        )

    def part(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}

    optimizer = None
    if info.get("optimizer") is not None:
        state: dict[int, dict[str, Any]] = {}
        for key, value in part("optim/").items():
            index, name = key.split("/", 1)
            state.setdefault(int(index), {})[name] = value
        for key, value in info["optimizer"]["scalars"].items():
            index, name = key.split("/", 1)
            state.setdefault(int(index), {})[name] = value
        state = dict(sorted(state.items()))
        optimizer = {"state": state, "param_groups": info["optimizer"]["param_groups"]}
    return Checkpoint(path, info, part("model/"), part("last/"), optimizer, part("rng/"))


def load_model(
    path: str | Path | Checkpoint,
    config: ModelConfig | None = None,
    device: str | torch.device = "cpu",
    *,
    which: str = "model",
) -> torch.nn.Module:
    """The network of a checkpoint in eval mode; `config`: refuse any other architecture."""
    checkpoint = path if isinstance(path, Checkpoint) else load_checkpoint(path)
    try:
        stored = checkpoint.model_config
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(
            f"{checkpoint.path} has an unreadable model config ({error})"
        ) from None
    if config is not None and config != stored:
        raise CheckpointError(
            f"{checkpoint.path} holds a {stored.name} network, not the {config.name} asked for; "
            "choose the matching --arch/--dropout, or another checkpoint"
        )
    model = build_model(stored)
    state = checkpoint.model if which == "model" else checkpoint.last
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise CheckpointError(
            f"{checkpoint.path}: its weights do not fit a {stored.name} network ({error})"
        ) from None
    return model.to(device).eval()
