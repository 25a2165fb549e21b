"""A trained network as a closed-loop policy: batched observations in, wheel speeds out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from marxbot_mj.expert.law import clamp_keeping_curvature
from marxbot_mj.world.constants import MAX_WHEEL_SPEED, SCAN_RAYS
from training.fit.data import scan_features
from training.net.checkpoint import load_checkpoint, load_model
from training.stages.ensemble import TemporalEnsemble

# Rows per forward pass. The float rounding of the conv and matmul kernels follows the shape of
# the batch they are given (measured, torch 2.13 CPU, AVX-512: a matmul of fewer than about 10
# rows rounds the rows after the last multiple of 4 otherwise than the same rows among 64; a
# conv of one row otherwise than among two), so the network runs on chunks of exactly this many
# rows, the last one padded. Every row then goes through kernels of one shape, at a position in
# the chunk that does not change its bits (a multiple of the matmul's row blocks), with results
# that do not depend on torch's thread count (tests/test_batch_invariance.py checks both on the
# machine it runs on): a run's commands, and so its trajectory, do not depend on the other runs
# in the batch nor on how many there are. 64: closed-loop evaluations run at about the speed of
# one pass over all rows; the pose network's 4 turned copies of a chunk are one pass of its conv
# stack (training.net.cpu_conv.CHUNK).
ROWS_PER_PASS = 64


def chunked_rows(obs: Any, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows a policy evaluates (the running slots where `obs.active` is given, else all)
    and the same padded to whole chunks of `chunk` with copies of the last row (valid inputs
    whose outputs are dropped), so every pass has one shape (ROWS_PER_PASS)."""
    n = len(obs.scan_distance)
    active = getattr(obs, "active", None)
    rows = np.arange(n) if active is None else np.flatnonzero(active)
    if len(rows) == 0:
        return rows, rows
    return rows, np.concatenate([rows, np.full(-len(rows) % chunk, rows[-1])])


class NetworkPolicy:
    """`policy(obs)` -> (N, 2) float64 left/right wheel speeds (m/s), clamped to +-0.30.

    `obs` has `scan_distance (N, 180)`, `scan_colour (N, 180, 3)` and `goal (N, 4)` (x, y,
    cos yaw, sin yaw in the station frame; read only by goal-conditioned networks), and may
    have `active (N,)`: then only those rows are evaluated (the others' speeds are 0).

    Each row's speeds are the same bits whatever the other rows are (the network runs on
    fixed-size chunks, `ROWS_PER_PASS`), so a run drives the same in a batch of any size.

    A network with memory (the scan-history network, `training.net.history_net`: its config's
    `history` K > 1) sees each slot's last K scans, newest first. They are kept per slot and
    start afresh with a slot's new run, which `obs.run` and `obs.step` (the control step of
    each slot's run) tell: a run's first step repeats its first scan K times, as in training
    (`SplitData.history_rows`). A slot called again at the same step has its newest scan
    replaced, not shifted in; a slot that skipped steps (a caller that did not call the policy
    at every step of the run) starts afresh too, counted in `history_restarts`.

    An action-chunking network (`training.net.chunk_net`: its config's `chunk` K > 1) predicts
    each step the next K commands; the command applied is ACT's temporal ensemble of the
    overlapping chunks' predictions for this step (`training.stages.ensemble`), kept per slot
    and started afresh with a slot's new run, by `obs.run` and `obs.step` too. Each predicted
    command is clamped as a feed-forward network's is, then blended (a convex combination, so
    within the clamp). `ensemble_decay`: another m than the config's (to measure it).

    `history`: the control steps of memory (the scans seen, or the chunks blended); a DAgger
    mixture shows a learner with more than 1 every step, driving or not.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        device: str | torch.device = "cpu",
        info: dict[str, Any] | None = None,
        ensemble_decay: float | None = None,
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.info = info or {}
        self.is_goal_conditioned = bool(model.config.goal_conditioned)
        # A network that learned the law's output before the clamp (the paper recipe's label)
        # is clamped as that output was, keeping the curvature; one that learned a clamped
        # label only exceeds ±0.30 m/s by its error, and is cut there per wheel.
        target = self.info.get("train", {}).get("target")
        self.keeps_curvature = target == "expert_command"
        self.rows_per_pass = ROWS_PER_PASS
        self.scans = int(getattr(model.config, "history", 1))  # per sample (net.history_net)
        self.chunk = int(getattr(model.config, "chunk", 1))  # commands per pass (net.chunk_net)
        self.history = max(self.scans, self.chunk)
        self.ensemble = None
        if self.chunk > 1:
            decay = model.config.ensemble_decay if ensemble_decay is None else ensemble_decay
            self.ensemble = TemporalEnsemble(self.chunk, decay)
        self.history_restarts = 0
        self._scans: np.ndarray | None = None  # (N, K, 180, 4) each slot's last K scans
        self._run = self._step = np.zeros(0, np.int64)  # (N,) what each slot's scans are of

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> NetworkPolicy:
        checkpoint = load_checkpoint(path)
        return cls(load_model(checkpoint, device=device), device, checkpoint.info)

    def reset(self, n_runs: int) -> None:
        """Start of a batch of runs: a feed-forward network has nothing to clear; a network
        with memory forgets every slot's scans or chunks."""
        self.n_runs = n_runs
        if self.scans > 1:
            self._allocate(n_runs)
        if self.ensemble is not None:
            self.ensemble.allocate(n_runs)

    def reset_slots(self, slots: np.ndarray) -> None:
        """New runs start in `slots`: their scan history or chunks start afresh."""
        if self.scans > 1 and self._scans is not None:
            self._run[np.asarray(slots, dtype=np.int64)] = -1
        if self.ensemble is not None:
            self.ensemble.forget(slots)

    def _allocate(self, n: int) -> None:
        self._scans = np.zeros((n, self.scans, SCAN_RAYS, 4), np.float32)
        self._run = np.full(n, -1, np.int64)
        self._step = np.full(n, -1, np.int64)

    def _remember(self, obs: Any, rows: np.ndarray, scan: np.ndarray) -> np.ndarray:
        """Shift the (R, 180, 4) scans of slots `rows` into their histories; return their
        (R, K, 180, 4) histories, newest first."""
        run, step = getattr(obs, "run", None), getattr(obs, "step", None)
        if run is None or step is None:
            raise ValueError(
                f"the {self.model.config.name} network remembers each run's last "
                f"{self.scans} scans, so its observations must say each slot's run and "
                "control step (obs.run, obs.step: runner.rollout.BatchObservation)"
            )
        n = len(obs.scan_distance)
        if self._scans is None or len(self._scans) != n:
            self._allocate(n)
        run = np.asarray(run, np.int64)[rows]
        step = np.asarray(step, np.int64)[rows]
        same_run = (self._run[rows] == run) & (step > 0)
        again = same_run & (self._step[rows] == step)  # called twice at one step
        shift = same_run & (self._step[rows] + 1 == step)
        fresh = ~(again | shift)
        self.history_restarts += int((fresh & (step > 0)).sum())
        history = self._scans[rows]  # a copy (fancy indexing)
        history[shift, 1:] = history[shift, :-1].copy()
        history[:, 0] = scan
        history[fresh] = scan[fresh, None]
        self._scans[rows] = history
        self._run[rows], self._step[rows] = run, step
        return history

    @torch.inference_mode()
    def __call__(self, obs: Any) -> np.ndarray:
        rows, padded = chunked_rows(obs, self.rows_per_pass)
        speeds = np.zeros((len(obs.scan_distance), 2))
        if len(rows) == 0:
            return speeds
        chunk = self.rows_per_pass
        k = self.scans
        if k > 1:  # each row's K scans, newest first, rows b*K .. b*K+K-1 (net.history_net)
            now = scan_features(obs.scan_distance[rows], obs.scan_colour[rows])
            history = self._remember(obs, rows, now)
            local = np.minimum(np.arange(len(padded)), len(rows) - 1)  # padded as `padded` is
            scan = np.ascontiguousarray(history[local]).reshape(-1, SCAN_RAYS, 4)
        else:
            scan = scan_features(obs.scan_distance[padded], obs.scan_colour[padded])
        scan = torch.from_numpy(scan).to(self.device).transpose(1, 2)
        goal = None
        if self.is_goal_conditioned:
            goal = np.asarray(obs.goal, dtype=np.float32)[padded]
            goal = torch.from_numpy(goal).to(self.device)
        # A chunking network's every command (B, 2K); else its forward, this step's (B, 2).
        run = self.model if self.ensemble is None else lambda *x: self.model.forward_parts(*x)[0]
        out = []
        for start in range(0, len(rows), chunk):
            part = slice(start, start + chunk)
            scans = slice(start * k, (start + chunk) * k)
            out.append(run(scan[scans], None if goal is None else goal[part]))
        wheels = torch.cat(out)[: len(rows)].reshape(-1, 2)  # (R * K, 2): one command a row
        if self.keeps_curvature:
            wheels = clamp_keeping_curvature(wheels.double().cpu().numpy(), MAX_WHEEL_SPEED)
        else:
            wheels = wheels.clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED).double().cpu().numpy()
        if self.ensemble is None:
            speeds[rows] = wheels
        else:
            blended = self.ensemble(obs, rows, wheels.reshape(len(rows), self.chunk, 2))
            speeds[rows] = np.clip(blended, -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)  # ulps of sums
        return speeds
