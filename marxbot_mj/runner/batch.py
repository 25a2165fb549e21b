"""Many runs at once on all cores, played by the episode's rules (`episode.py`).

A `Rollout` (`rollout.py`) is N slots of runs on one simulation backend, advanced one control
step at a time: `observe()` scans every slot and evaluates the expert there (so every visited
state carries the expert's label, whatever drives), `act(command)` applies a command by the
episode's rules and steps the physics. `BatchRunner` drives rollouts two ways:

* `run()` — continuous batching over a list of runs: a slot whose run ends takes the next run
  at once, and the policy is called once per control step on the whole batch. With two or more
  threads the slots are split into two lanes, each a rollout driven by its own Python thread:
  MuJoCo releases the GIL while it steps and casts rays, so one lane's Python (expert, policy,
  bookkeeping) runs while the other lane's physics does, and the cores stay busy.
* `reset()` / `step()` — driven from outside, one control step for all slots per call (a
  vectorised environment, a mixture of expert and learner), with autoreset left to the caller.

Every run is independent of the others, of its slot and of the thread count, so one seed
reproduces a dataset bit for bit.
"""

from __future__ import annotations

import copy
import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from marxbot_mj.episode import rules as E
from marxbot_mj.runner.backend import Simulator, record
from marxbot_mj.runner.rollout import STEP_RECORD, BatchObservation, Policy, Rollout
from marxbot_mj.world.geometry import pose_errors
from marxbot_mj.world.scene import build_model, build_static_model
from marxbot_mj.world.stations import check_poses


@dataclass(frozen=True)
class StepResult:
    """One control step of `BatchRunner.step`, for all N slots (rows of empty slots: stale)."""

    values: dict[str, np.ndarray]  # the step's values per slot, keyed as STEP_RECORD
    reward: np.ndarray  # (N,) float: of the pose this step reached, as the dm_env task's
    done: np.ndarray  # (N,) bool: the slot's run ended with this step
    at_goal: np.ndarray  # (N,) bool: ... at the goal (a terminal state), not by the time limit
    results: dict[int, dict[str, Any]]  # slot -> the run's result, for the slots that ended


class BatchRunner:
    """Plays runs of one episode config on `capacity` slots, on the lanes of `simulator`'s
    backend (MuJoCo's: two lanes of `MujocoBatchBackend`, see the module docstring; Warp's: one
    lane of all slots); `threads` 0 means all cores."""

    def __init__(
        self,
        config: E.EpisodeConfig,
        capacity: int,
        threads: int = 0,
        simulator: Simulator | None = None,
    ):
        if threads < 0:
            raise ValueError(f"threads must be >= 0 (0 = all cores), got {threads}")
        self.config, self.capacity = config, capacity
        self.simulator = simulator or Simulator()
        variant = config.variant  # a station scale and distractors are compiled in
        self.model = build_model(
            config.station, rangefinders=False, substeps=config.substeps, variant=variant
        )
        static = build_static_model(config.station, variant=variant)
        self.lanes = self.simulator.lanes(self.model, static, capacity, threads)
        self._rollouts: list[Rollout] | None = None
        self._observation: BatchObservation | None = None
        self._held = np.zeros(capacity, bool)  # slots whose ended run is kept (step(hold=True))

    def record(self) -> dict[str, Any]:
        """The backend and device these runs are simulated on, as datasets record them."""
        return record(self.lanes, self.simulator)

    # --- continuous batching ---------------------------------------------------------------

    def run(
        self,
        initial_poses: np.ndarray,
        goal_poses: np.ndarray,
        policy: Policy | None = None,
        *,
        seed: int = 0,
        run_ids: np.ndarray | None = None,
        on_step: Callable[[int], None] | None = None,
    ) -> Iterator[tuple[int, dict[str, np.ndarray], dict[str, Any]]]:
        """Run every run to its end, yielding `(run, steps, result)` as each finishes.

        Row k of the arrays is run `run_ids[k]` of the seed (default k), which chooses its noise
        streams. Runs finish
        out of order; lane k takes runs k, k + lanes, ... so both lanes finish early runs first.
        `steps` holds the run's per-step arrays (length, ...); `result` its length,
        steps_to_goal (-1 never), reached and final_pose. `policy` None drives with the expert
        itself. `on_step(samples)` is called with the control steps simulated so far.
        """
        n_runs = len(initial_poses)
        if n_runs == 0:
            return
        check_poses(initial_poses, name="initial pose")
        lanes = self.lanes[:n_runs]
        policies = [policy] + [copy.deepcopy(policy) for _ in lanes[1:]]
        samples = [0] * len(lanes)
        stop = threading.Event()
        runs = np.arange(n_runs) if run_ids is None else np.asarray(run_ids, dtype=np.int64)
        drives = [
            _drive(
                Rollout(lane, self.config, min(lane.capacity, len(runs[k :: len(lanes)]))),
                runs[k :: len(lanes)],
                initial_poses[k :: len(lanes)],
                goal_poses[k :: len(lanes)],
                lane_policy,
                seed,
                samples,
                k,
                stop,
            )
            for k, (lane, lane_policy) in enumerate(zip(lanes, policies, strict=True))
        ]
        if len(drives) == 1:  # one lane: no thread, so tracebacks and Ctrl-C stay simple
            for item in drives[0]:
                yield item
                if on_step is not None:
                    on_step(sum(samples))
            return
        yield from _interleave(drives, stop, lambda: on_step and on_step(sum(samples)))

    # --- driven from outside, a step at a time -----------------------------------------------

    def reset(
        self,
        initial_poses: np.ndarray,
        goal_poses: np.ndarray,
        runs: np.ndarray,
        seeds: np.ndarray | int = 0,
        *,
        slots: np.ndarray | None = None,
    ) -> None:
        """Start runs in `slots` (default: all): run `runs[k]` of seed `seeds[k]` (for its noise
        streams) from `initial_poses[k]` towards `goal_poses[k]`. A slot whose run ended stays
        empty until it is reset."""
        if self._rollouts is None:
            self._rollouts = [Rollout(lane, self.config) for lane in self.lanes]
        slots = np.arange(self.capacity) if slots is None else np.asarray(slots, dtype=np.int64)
        initial_poses = np.asarray(initial_poses, dtype=np.float64).reshape(len(slots), 3)
        goal_poses = np.asarray(goal_poses, dtype=np.float64).reshape(len(slots), 3)
        runs = np.asarray(runs).reshape(len(slots))
        seeds = np.broadcast_to(np.asarray(seeds), runs.shape)
        check_poses(initial_poses, name="initial pose")
        for rollout, (lo, hi) in zip(self._rollouts, self._bounds(), strict=True):
            mine = (slots >= lo) & (slots < hi)
            if mine.any():
                rollout.start(
                    slots[mine] - lo, initial_poses[mine], goal_poses[mine], runs[mine], seeds[mine]
                )
        self._held[slots] = False
        self._observation = None

    def observation(self) -> BatchObservation:
        """Every slot's observation at the current step, observed once per step (observing has
        effects: goal progress, the expert's state, scan noise)."""
        if self._rollouts is None:
            raise RuntimeError("call reset() before observation() or step()")
        if self._observation is None:
            parts = [rollout.observe() for rollout in self._rollouts]
            fields = BatchObservation.__dataclass_fields__
            self._observation = BatchObservation(
                *(np.concatenate([getattr(p, f) for p in parts]) for f in fields)
            )
        return self._observation

    def step(self, command: np.ndarray | None = None, *, hold: bool = False) -> StepResult:
        """Apply (capacity, 2) wheel commands (None: the expert's) to every running slot, one
        control step; rows of empty slots are ignored.

        With `hold`, a run that ends keeps its slot: the next `observation()` observes its final
        state (scan, goal progress, the expert's label), as the dm_env task observes its last
        state, and `step()` refuses to go on until the slot is reset or `release`d. Without it
        (and in `run()`) the final state is never observed: datasets record none."""
        if self._held.any():
            raise RuntimeError(
                f"slots {np.flatnonzero(self._held).tolist()} hold runs that ended: reset() or "
                "release() them before the next step()"
            )
        self.observation()
        command = None if command is None else np.asarray(command, dtype=np.float64)
        values, rewards, done, at_goal, results = [], [], [], [], {}
        for rollout, (lo, hi) in zip(self._rollouts, self._bounds(), strict=True):
            ended, goal = rollout.act(None if command is None else command[lo:hi])
            final = rollout.backend.poses(rollout.n)
            rewards.append(E.reward(*pose_errors(final, rollout.goals)))  # of the pose reached
            for slot in np.flatnonzero(ended):
                results[lo + int(slot)] = rollout.result(slot, final[slot])
            if hold:
                self._held[lo:hi] |= ended
            else:
                rollout.run_of[ended] = -1
            values.append(rollout.step_values)
            done.append(ended)
            at_goal.append(goal)
        self._observation = None
        merged = {k: np.concatenate([v[k] for v in values]) for k, _, _ in STEP_RECORD}
        return StepResult(
            merged,
            np.concatenate(rewards),
            np.concatenate(done),
            np.concatenate(at_goal),
            results,
        )

    def release(self, slots: np.ndarray) -> None:
        """Empty `slots` whose ended runs `step(hold=True)` kept. The step's observation stays
        valid (observing twice would draw scan noise and move the expert twice)."""
        slots = np.asarray(slots, dtype=np.int64)
        if not np.all(self._held[slots]):
            raise ValueError(f"release() takes slots held by step(hold=True), got {slots.tolist()}")
        for rollout, (lo, hi) in zip(self._rollouts, self._bounds(), strict=True):
            mine = slots[(slots >= lo) & (slots < hi)]
            rollout.run_of[mine - lo] = -1
        self._held[slots] = False

    def _bounds(self) -> list[tuple[int, int]]:
        edges = np.cumsum([0] + [lane.capacity for lane in self.lanes])
        return list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))


_DONE = object()


def _interleave(drives, stop: threading.Event, tick: Callable[[], Any]):
    """Run each generator of `drives` on its own thread, yielding their items as they come;
    a failure in any is raised here, and closing or interrupting this stops them all."""
    out: queue.Queue = queue.Queue()

    def work(drive) -> None:
        try:
            for item in drive:
                out.put(item)
        except BaseException as error:  # noqa: BLE001 - handed to the consumer, re-raised there
            out.put(error)
        finally:
            out.put(_DONE)

    threads = [threading.Thread(target=work, args=(d,), daemon=True) for d in drives]
    for thread in threads:
        thread.start()
    try:
        running = len(threads)
        while running:
            try:
                item = out.get(timeout=0.1)  # a timeout keeps Ctrl-C responsive
            except queue.Empty:
                tick()
                continue
            if item is _DONE:
                running -= 1
            elif isinstance(item, BaseException):
                raise item
            else:
                yield item
                tick()
    finally:
        stop.set()
        for thread in threads:
            thread.join()


def _drive(
    rollout: Rollout,
    runs: np.ndarray,
    initial_poses: np.ndarray,
    goal_poses: np.ndarray,
    policy: Policy | None,
    seed: int,
    samples: list[int],
    lane_index: int,
    stop: threading.Event,
) -> Iterator[tuple[int, dict[str, np.ndarray], dict[str, Any]]]:
    """The continuous-batching loop of one lane over `runs` (k-th run: the k-th poses)."""
    T, n = rollout.config.max_steps, rollout.n
    if policy is not None:
        policy.reset(n)
    rec = {key: np.empty((T, n, *shape), dtype) for key, shape, dtype in STEP_RECORD}
    next_run = 0

    def fill(slots: np.ndarray) -> None:
        nonlocal next_run
        slots = slots[: max(0, len(runs) - next_run)]
        if len(slots) == 0:
            return
        new = slice(next_run, next_run + len(slots))
        next_run += len(slots)
        rollout.start(slots, initial_poses[new], goal_poses[new], runs[new], seed)
        if policy is not None and hasattr(policy, "reset_slots"):
            policy.reset_slots(slots)

    fill(np.arange(n))
    while rollout.active.any() and not stop.is_set():
        obs = rollout.observe()
        command = None
        if policy is not None:
            command = policy(obs)
        rows = np.flatnonzero(obs.active)
        tr = rollout.t[rows]
        done, _ = rollout.act(command)
        full = len(rows) == n
        for key, value in rollout.step_values.items():
            rec[key][tr, rows] = value if full else value[rows]
        samples[lane_index] += len(rows)
        finished = np.flatnonzero(done)
        if len(finished):
            final = rollout.backend.poses(n)
            for slot in finished:
                length = int(rollout.t[slot])
                steps = {key: value[:length, slot].copy() for key, value in rec.items()}
                yield int(rollout.run_of[slot]), steps, rollout.result(slot, final[slot])
            rollout.run_of[finished] = -1
            fill(finished)
