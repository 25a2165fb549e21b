"""ACT's temporal ensembling (Zhao et al. 2023, "Learning Fine-Grained Bimanual Manipulation with
Low-Cost Hardware", section 3.3), kept per slot: the action-chunking network (training.net.
chunk_net) predicts, at each step, the next K commands of its run; the command applied at step t
is the weighted mean of every prediction of step t among the chunks made at steps t-K+1 .. t of
the same run, weights w_i = exp(-m i) normalised over them, i = 0 the oldest prediction (m:
ACT's 0.01 by default, their code's `k`). A run's first steps have fewer chunks to blend.

Shared by `NetworkPolicy` and `OnnxPolicy`, so an exported controller blends as the torch one.
Batch-invariant: each slot's mean is the same float64 operations, in the same order (oldest
first), whatever the other slots hold; the weights come from a table computed once, not from a
vectorised exp whose last bit may follow an element's position in the array.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def ensemble_weights(chunk: int, decay: float) -> np.ndarray:
    """(K, K) float64: row n - 1 holds the normalised weights of n predictions, oldest first
    (the rest zeros)."""
    table = np.zeros((chunk, chunk))
    for n in range(1, chunk + 1):
        raw = [math.exp(-decay * i) for i in range(n)]
        total = math.fsum(raw)
        table[n - 1, :n] = [w / total for w in raw]
    return table


class TemporalEnsemble:
    """Each slot's last K chunks (ring position step % K) and the step each was made at."""

    def __init__(self, chunk: int, decay: float):
        self.chunk, self.decay = int(chunk), float(decay)
        self.weights = ensemble_weights(self.chunk, self.decay)
        self.allocate(0)

    def allocate(self, n: int) -> None:
        """`n` slots with no chunks yet."""
        k = self.chunk
        self._chunks = np.zeros((n, k, k, 2))  # slot, ring position, command of the chunk
        self._made = np.full((n, k), -1, np.int64)  # the step each ring position's chunk is of
        self._run = np.full(n, -1, np.int64)

    def forget(self, slots: np.ndarray) -> None:
        """New runs start in `slots`: their chunks are of the runs before."""
        slots = np.asarray(slots, dtype=np.int64)
        if len(self._run):
            self._made[slots], self._run[slots] = -1, -1

    def __call__(self, obs: Any, rows: np.ndarray, chunks: np.ndarray) -> np.ndarray:
        """Keep the (R, K, 2) `chunks` made now by slots `rows` of `obs` (whose `run` and `step`
        say each slot's run and control step); return the blended (R, 2) commands of this step.
        A slot called again at one step has that step's chunk replaced."""
        run, step = getattr(obs, "run", None), getattr(obs, "step", None)
        if run is None or step is None:
            raise ValueError(
                f"an action-chunking policy blends each run's last {self.chunk} chunks, so its "
                "observations must say each slot's run and control step (obs.run, obs.step: "
                "runner.rollout.BatchObservation)"
            )
        n, k = len(obs.scan_distance), self.chunk
        if len(self._run) != n:
            self.allocate(n)
        run = np.asarray(run, np.int64)[rows]
        step = np.asarray(step, np.int64)[rows]
        fresh = (self._run[rows] != run) | (step == 0)
        made = self._made[rows]  # copies (fancy indexing), written back below
        made[fresh] = -1
        held = self._chunks[rows]
        here = np.arange(len(rows))
        position = step % k
        held[here, position] = chunks
        made[here, position] = step
        self._chunks[rows], self._made[rows], self._run[rows] = held, made, run
        # Ages K-1 .. 0, oldest first: the chunk made `age` steps ago predicted this step as its
        # command number `age`.
        ok = [
            (made[here, (step - age) % k] == step - age) & (step >= age)  # -1: none made
            for age in range(k - 1, -1, -1)
        ]
        count = np.sum(ok, axis=0)  # >= 1: this step's own chunk
        rank = np.zeros(len(rows), np.int64)
        blended = np.zeros((len(rows), 2))
        for age, valid in zip(range(k - 1, -1, -1), ok, strict=True):
            weight = np.where(valid, self.weights[count - 1, np.minimum(rank, k - 1)], 0.0)
            prediction = np.where(valid[:, None], held[here, (step - age) % k, age], 0.0)
            blended = blended + weight[:, None] * prediction
            rank += valid
        return blended
