"""N slots of runs on one simulation backend, played a control step at a time by the episode's
rules (`episode.py`): what a policy sees (`BatchObservation`), what it is (`Policy`), and the
`Rollout` that the runner drives (`runner.py`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from marxbot_mj.episode import rules as E
from marxbot_mj.episode import variants as V
from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.runner.backend import SimulationBackend
from marxbot_mj.world import constants as C
from marxbot_mj.world import variants as W
from marxbot_mj.world.geometry import goal_reached, pose_errors
from marxbot_mj.world.scanner import sees_station


@dataclass(frozen=True)
class BatchObservation:
    """What a policy sees at one control step, for N slots (views valid until the next step)."""

    scan_distance: np.ndarray  # (N, 180) float32, m
    scan_colour: np.ndarray  # (N, 180, 3) uint8, RGB
    goal: np.ndarray  # (N, 4) float32, (x, y, cos yaw, sin yaw) station frame
    robot_pose: np.ndarray  # (N, 3) privileged true pose, for omniscient policies only
    goal_pose: np.ndarray  # (N, 3)
    active: np.ndarray  # (N,) bool: slots with a run going; others' outputs are ignored
    expert_command: np.ndarray  # (N, 2) the expert's clamped command here (m/s): its label
    run: np.ndarray  # (N,) int: the run each slot holds (-1: none), for per-run streams
    step: np.ndarray  # (N,) int: the control step of each slot's run


class Policy(Protocol):
    """Drives N slots. `reset(n)` once per batch; an optional `reset_slots(slots)` is called when
    new runs start in those slots (for policies with per-run state).

    With two lanes, the second lane drives a deep copy (`copy.deepcopy`) of the policy, reset
    for its own slots, from its own thread: the two are called concurrently and share no state.
    """

    def reset(self, n_runs: int) -> None: ...

    def __call__(self, obs: BatchObservation) -> np.ndarray: ...  # (N, 2) m/s


# Per-step arrays of a run, in the order of the dataset's step keys.
STEP_RECORD = (
    ("scan_distance", (C.SCAN_RAYS,), np.float32),
    ("scan_colour", (C.SCAN_RAYS, 3), np.uint8),
    ("robot_pose", (3,), np.float64),
    ("goal_pose", (3,), np.float64),
    ("expert_command", (2,), np.float32),
    ("expert_command_clamped", (2,), np.float32),
    ("applied_command", (2,), np.float32),
    ("position_error", (), np.float32),
    ("heading_error", (), np.float32),
    ("goal_reached", (), bool),
    ("station_contact", (), bool),
)


class Rollout:
    """N slots of runs on one backend under one episode config, a control step at a time.

    State per slot: the run it holds (-1: empty), its control steps so far `t`, the step it
    first reached the goal (-1: not yet), its goal, noise generators and expert state.
    """

    def __init__(
        self,
        backend: SimulationBackend,
        config: E.EpisodeConfig,
        n: int | None = None,
        expert: ExpertConfig | None = None,
    ):
        """`expert`: other expert parameters than the episode's (to measure variants)."""
        n = self.n = backend.capacity if n is None else n  # slots: rows 0 .. n - 1
        self.backend, self.config = backend, config
        self.expert = Expert(config.expert_config if expert is None else expert)
        self.expert.reset(n)
        self.run_of = np.full(n, -1)
        self.t = np.zeros(n, dtype=np.int64)
        self.first_reached = np.full(n, -1, dtype=np.int64)
        self.goals = np.zeros((n, 3))
        self.contact = np.zeros(n, bool)
        self.noises: list[E.RunNoise | None] = [None] * n  # each run's perturbation streams
        self.queue = E.command_queue(config, n)
        self.distance = np.zeros((n, C.SCAN_RAYS), np.float32)
        self.colour = np.zeros((n, C.SCAN_RAYS, 3), np.uint8)
        self.step_values: dict[str, np.ndarray] = {}
        self._mocap = _check_variant(backend, config)

    def start(
        self,
        slots: np.ndarray,
        initial: np.ndarray,
        goals: np.ndarray,
        runs: np.ndarray,
        seeds: np.ndarray | int,
    ) -> None:
        """Begin runs in `slots`: run `runs[k]` of seed `seeds[k]` (for its noise streams)."""
        seeds = np.broadcast_to(np.asarray(seeds), np.shape(runs))
        self.run_of[slots], self.t[slots], self.first_reached[slots] = runs, 0, -1
        self.goals[slots], self.contact[slots] = goals, False
        for k, (slot, run, seed) in enumerate(zip(slots, runs, seeds, strict=True)):
            self.noises[slot] = E.run_noise(self.config, int(seed), int(run), initial[k], goals[k])
        if self.queue is not None:
            self.queue.reset(slots)
        self.expert.reset_slots(slots)
        self.backend.reset(slots, initial)
        if self._mocap is not None:
            nmocap = self.backend.model.nmocap
            poses = [V.mocap_poses(self.noises[s].layout, self._mocap, nmocap) for s in slots]
            self.backend.place(slots, *(np.stack(p) for p in zip(*poses, strict=True)))

    @property
    def active(self) -> np.ndarray:
        return self.run_of >= 0

    def observe(self) -> BatchObservation:
        """Scan every running slot, note goal progress, evaluate the expert. Rows of empty slots
        keep stale scans; their values are never recorded."""
        active = self.active
        rows = np.flatnonzero(active)
        poses = self.backend.poses(self.n)
        colour_range = self.config.colour_range
        scanned_from = E.scan_poses(poses, rows, self.config, self.noises)
        if len(rows) == self.n:
            distance, colour = self.backend.scan(rows, scanned_from, colour_range)
        else:
            distance, colour = self.distance, self.colour
            distance[rows], colour[rows] = self.backend.scan(rows, scanned_from[rows], colour_range)
        self.distance, self.colour = distance, colour
        # The expert knows the true poses and searches on the clean scan (the station's alone:
        # no palette, no distractors): its labels stay right.
        sees = sees_station(colour)
        distance, colour = E.see_variants(
            distance, colour, scanned_from, rows, self.config, self.noises
        )
        distance, colour = E.perturb_scans(distance, colour, self.config, rows, self.noises)
        pos_err, head_err = pose_errors(poses, self.goals)
        reached = goal_reached(pos_err, head_err)
        E.note_goal(self.first_reached, self.t, reached, active)
        raw, clamped = self.expert(poses, self.goals, active, sees_station=sees)
        self.step_values = {
            "scan_distance": distance,
            "scan_colour": colour,
            "robot_pose": poses,
            "goal_pose": self.goals,
            "expert_command": raw,
            "expert_command_clamped": clamped,
            "position_error": pos_err,
            "heading_error": head_err,
            "goal_reached": reached,
            "station_contact": self.contact,
        }
        goal = E.goal_observation(self.goals)
        return BatchObservation(
            distance, colour, goal, poses, self.goals, active, clamped, self.run_of.copy(),
            self.t.copy(),
        )  # fmt: skip

    def act(self, command: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Apply (N, 2) commands (None: the expert's) to the running slots and step their
        physics; returns (done, at_goal), (N,) each. `step_values` then holds this step's
        values, `applied_command` included (before `t` moved on)."""
        rows = np.flatnonzero(self.active)
        if command is None:
            command = self.step_values["expert_command_clamped"].astype(np.float64)
        applied = E.apply_command(command, self.config, rows, self.noises, queue=self.queue)
        self.step_values["applied_command"] = applied
        self.backend.step(rows, applied[rows])
        self.contact = self.backend.contacts(self.n)
        self.t[rows] += 1
        return E.episode_done(self.first_reached, self.t, self.config, self.active)

    def result(self, slot: int, final_pose: np.ndarray) -> dict[str, Any]:
        return {
            "length": int(self.t[slot]),
            "steps_to_goal": int(self.first_reached[slot]),
            "reached": bool(self.first_reached[slot] >= 0),
            "final_pose": final_pose.copy(),
        }


def expert_commands(
    backend: SimulationBackend,
    config: E.EpisodeConfig,
    initial: np.ndarray,
    goals: np.ndarray,
    steps: int,
) -> list[np.ndarray]:
    """The (N, 2) commands applied at each of `steps` control steps while the episode's expert
    drives runs 0 .. N - 1 from `initial` to `goals` on `backend` (run seed 0): the open-loop
    command sequence with which two backends are compared from the same starts."""
    rows = np.arange(len(initial))
    recorder = Rollout(backend, config)
    recorder.start(rows, initial, goals, rows, 0)
    commands = []
    for _ in range(steps):
        recorder.observe()
        recorder.act(None)
        commands.append(recorder.step_values["applied_command"].copy())
    return commands


def _check_variant(backend: SimulationBackend, config: E.EpisodeConfig) -> np.ndarray | None:
    """The distractors' mocap ids in the backend's model (None without them); a model or a
    backend that cannot play the episode's station variant gets a ValueError saying why."""
    model = getattr(backend, "model", None)
    if model is not None and W.scale_of(model) != config.station_scale:
        raise ValueError(
            f"the backend's model has the station at scale {W.scale_of(model)}, the episode "
            f"{config.station_scale}: build it with scene.build_model(config.station, ..., "
            "variant=config.variant)"
        )
    if not config.distractors:
        return None
    if not hasattr(backend, "place"):
        raise ValueError(
            f"the {type(backend).__name__} cannot place distractors per run (it has no "
            "mocap placement): play episodes with distractors on the mujoco backend"
        )
    return W.mocap_ids(model, config.distractors)
