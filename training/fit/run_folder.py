"""A training run's folder (docs/TRAINING.md): what may be in it, and whether the checkpoint in
it can be resumed under the settings asked for."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from marxbot_mj.data.output import OutputKind
from training.fit.config import RESUMABLE_CHANGES, TrainConfig
from training.net.checkpoint import CheckpointError
from training.net.config import differing_keys

RUN_FORMAT = "marxbot-mj-training-run"
RUN_FILES = {"config.json", "checkpoint.safetensors", "metrics.json", "README.md", "figures"}


class TrainingError(ValueError):
    """Training cannot go on as asked (a diverging loss, a run folder that is not ours)."""


def _is_earlier_run(out: Path) -> bool:
    """A run folder written before folders carried a manifest: only RUN_FILES (and the
    checkpoint's temporary file), with our config.json."""
    names = {p.name for p in out.iterdir() if not p.name.startswith("checkpoint.safetensors.")}
    try:
        ours = json.loads((out / "config.json").read_text()).get("format") == RUN_FORMAT
    except (OSError, ValueError, AttributeError):
        return False
    return ours and names <= RUN_FILES


TRAINING_RUN = OutputKind(
    "training run", "train", tuple(sorted(RUN_FILES)), resumable=True, legacy=_is_earlier_run
)


def check_resumable(info: dict[str, Any], config: TrainConfig, identity: str, out: Path) -> None:
    """Refuse a checkpoint of another network, other settings or other data."""
    stored = TrainConfig.from_dict(info["train"])
    if stored.model != config.model:
        raise CheckpointError(
            f"{out} holds a checkpoint of the {stored.model.name} network; this run asks for "
            f"{config.model.name}: pass another --out, or the same network options (--arch, "
            "--dropout, --goal-join, --scan-input, --colour-from, --estimate-turns) to resume it"
        )
    fixed = {k: v for k, v in stored.to_dict().items() if k not in RESUMABLE_CHANGES}
    asked = {k: v for k, v in config.to_dict().items() if k not in RESUMABLE_CHANGES}
    if fixed != asked:
        diff = differing_keys(fixed, asked)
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


def dataset_identity(datasets: list) -> str:
    """What a run was trained on: the dataset's identity, or a hash of several."""
    if len(datasets) == 1:
        return datasets[0].identity
    text = json.dumps([d.identity for d in datasets])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def is_finished(state: dict, config: TrainConfig) -> bool:
    """Whether a run in `state` (a checkpoint's info) has nothing left to do under `config`: a
    larger --max-epochs extends a run that its epoch cap stopped."""
    stopped, epochs = state.get("stopped"), len(state.get("history", []))
    return stopped is not None and (stopped != "max_epochs" or epochs >= config.max_epochs)
