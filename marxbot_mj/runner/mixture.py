"""A mixture of the expert and a learner, as DAgger rolls out: the expert's command with
probability beta, the learner's otherwise.

One coin per run and control step, drawn from the run's own stream (`SeedSequence([seed, run,
3])`), so the mixture plays a run the same way whatever slot or thread holds it.
"""

from __future__ import annotations

import copy

import numpy as np

from marxbot_mj.runner.rollout import BatchObservation, Policy


class MixturePolicy:
    def __init__(self, learner: Policy | None, beta: float, seed: int):
        if isinstance(beta, bool) or not isinstance(beta, int | float) or not 0 <= beta <= 1:
            raise ValueError(f"beta must be a probability in [0, 1], got {beta!r}")
        if learner is None and beta < 1:
            raise ValueError("a mixture with beta < 1 needs a learner")
        self.learner, self.beta, self.seed = learner, float(beta), seed
        self.expert_steps = self.learner_steps = 0

    def __deepcopy__(self, memo: dict) -> MixturePolicy:  # a lane's copy: its own learner copy
        return MixturePolicy(copy.deepcopy(self.learner, memo), self.beta, self.seed)

    def reset(self, n_runs: int) -> None:
        if self.learner is not None:
            self.learner.reset(n_runs)
        self._runs = np.full(n_runs, -1)
        self._coins: list[np.random.Generator | None] = [None] * n_runs

    def reset_slots(self, slots: np.ndarray) -> None:
        if self.learner is not None and hasattr(self.learner, "reset_slots"):
            self.learner.reset_slots(slots)

    def __call__(self, obs: BatchObservation) -> np.ndarray:
        rows = np.flatnonzero(obs.active)
        use_expert = np.ones(len(obs.active), bool)
        for slot in rows:
            if self._runs[slot] != obs.run[slot]:
                self._runs[slot] = obs.run[slot]
                stream = np.random.SeedSequence([self.seed, int(obs.run[slot]), 3])
                self._coins[slot] = np.random.default_rng(stream)
            use_expert[slot] = self._coins[slot].uniform() < self.beta
        self.expert_steps += int(use_expert[rows].sum())
        self.learner_steps += int((~use_expert[rows]).sum())
        # A learner with memory (a scan history) sees every step, driving or not, so that its
        # history is that of the run it would drive.
        if use_expert[rows].all() and getattr(self.learner, "history", 1) <= 1:
            return obs.expert_command.astype(np.float64)
        learned = np.asarray(self.learner(obs), np.float64)
        return np.where(use_expert[:, None], obs.expert_command, learned)
