"""A model ensemble: several trained networks that drive as one, each step's command the mean of
theirs (Lakshminarayanan et al. 2017's deep ensembles, used here for the mean only). Networks
trained from other seeds err differently near the goal (the along-axis bias of
docs/TRAINING.md is a draw of the training seed), so their mean may be finer than any of them.

`marxbot-mj evaluate --model A,B,C` drives one; every member must have been trained for the
same task and station. Batch-invariant as its members are: a row's mean is the same float64
sum, in the members' order, whatever the other rows hold.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from training.stages.policy import NetworkPolicy

SEPARATOR = ","  # between the members' folders in --model


def member_paths(model: str | Path) -> list[Path]:
    """The folders a --model names: one, or several joined by commas (an ensemble)."""
    return [Path(p) for p in str(model).split(SEPARATOR) if p]


class MeanPolicy:
    """`policy(obs)` -> (N, 2) the mean of the members' wheel speeds (each clamped, so the mean
    is within the clamp)."""

    def __init__(self, members: list[NetworkPolicy], paths: list[Path]):
        if len(members) < 2:
            raise ValueError("an ensemble needs two networks or more (--model A,B[,C...])")
        first = members[0].info["dataset"]
        for path, member in zip(paths[1:], members[1:], strict=True):
            other = member.info["dataset"]
            for key in ("task", "station"):
                if other[key] != first[key]:
                    raise ValueError(
                        f"the ensemble's networks must share their {key}: {paths[0]} was "
                        f"trained for {first[key]!r}, {path} for {other[key]!r}"
                    )
        self.members, self.paths = members, paths
        self.info: dict[str, Any] = members[0].info
        self.is_goal_conditioned = members[0].is_goal_conditioned

    @classmethod
    def from_checkpoints(cls, paths: list[Path]) -> MeanPolicy:
        return cls([NetworkPolicy.from_checkpoint(p) for p in paths], paths)

    @property
    def name(self) -> str:
        return f"mean of {len(self.members)}"

    def reset(self, n_runs: int) -> None:
        for member in self.members:
            member.reset(n_runs)

    def reset_slots(self, slots: np.ndarray) -> None:
        for member in self.members:
            member.reset_slots(slots)

    def __call__(self, obs: Any) -> np.ndarray:
        total = self.members[0](obs)
        for member in self.members[1:]:
            total = total + member(obs)
        return total / len(self.members)


def ensemble_digest(digests: list[str]) -> str:
    """Names an ensemble in its evaluations: SHA-256 of its members' digests in order, 12 hex."""
    return hashlib.sha256(",".join(digests).encode()).hexdigest()[:12]
