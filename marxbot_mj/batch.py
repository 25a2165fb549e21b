"""Many runs at once on all cores: MuJoCo 4's batch API steps the simulations on a thread pool.

The policy is called once per control step on the whole batch (`BatchObservation` of N runs in,
(N, 2) wheel speeds out); the expert is evaluated at every visited state whatever the policy, so
learned controllers are compared with it along their own trajectories. Every run is independent
of the others and of the thread count, so one seed reproduces a dataset bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import mujoco.batch
import numpy as np

from marxbot_mj import constants as C
from marxbot_mj import scanner
from marxbot_mj.expert import Expert, ExpertConfig
from marxbot_mj.model import build_model, resting_height
from marxbot_mj.physics import check_pose, yaw_from_quat
from marxbot_mj.tasks import goal_observation, goal_reached, pose_errors


@dataclass(frozen=True)
class BatchObservation:
    """What a policy sees at one control step, for N runs."""

    scan_distance: np.ndarray  # (N, 180) float32, m
    scan_colour: np.ndarray  # (N, 180, 3) float32, RGB
    goal: np.ndarray  # (N, 4) float32, (x, y, cos yaw, sin yaw) station frame
    robot_pose: np.ndarray  # (N, 3) privileged true pose, for omniscient policies only
    goal_pose: np.ndarray  # (N, 3)
    active: np.ndarray  # (N,) bool: runs still going; others' outputs are ignored


class Policy(Protocol):
    """Drives N slots. `reset(n)` once per batch; an optional `reset_slots(slots)` is called when
    new runs start in those slots (for policies with per-run state)."""

    def reset(self, n_runs: int) -> None: ...

    def __call__(self, obs: BatchObservation) -> np.ndarray: ...  # (N, 2) m/s


@dataclass(frozen=True)
class RunnerConfig:
    station: str = "mono"
    max_steps: int = C.EPISODE_STEPS  # 200 control steps (paper)
    steps_after_goal: int = C.STEPS_AFTER_GOAL  # 10 (paper)
    wheel_noise: float = 0.0  # Enki's +-2 % multiplicative noise is optional for us
    threads: int = 0  # 0: all cores

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        if self.steps_after_goal < 0:
            raise ValueError(f"steps_after_goal must be >= 0, got {self.steps_after_goal}")
        if not 0.0 <= self.wheel_noise < 1.0:
            raise ValueError(f"wheel_noise must be in [0, 1), got {self.wheel_noise}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0 = all cores), got {self.threads}")


class BatchRunner:
    """Holds one `mujoco.batch.Batch` and runs blocks of up to `capacity` runs on it."""

    def __init__(self, config: RunnerConfig, capacity: int, expert_config: ExpertConfig):
        self.config = config
        self.model = build_model(config.station, rangefinders=False)
        self.capacity = capacity
        self.batch = mujoco.batch.Batch(
            self.model, capacity, nthread=config.threads, persistent=True
        )
        self.expert_config = expert_config
        m = self.model
        self._substeps = int(round(C.CONTROL_TIMESTEP / m.opt.timestep))
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, C.ROOT_JOINT)
        self._q, self._v = m.jnt_qposadr[root], m.jnt_dofadr[root]
        self._body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.ROBOT_BODY)
        self._contact = m.sensor_adr[
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)
        ]
        self._rest_z = resting_height(m)
        self._colours = scanner.geom_colours(m)
        self._actuators = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
            for n in (C.LEFT_MOTOR, C.RIGHT_MOTOR)
        ]
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self.sensordata = self.batch.bind("sensordata")

    def poses(self, n: int) -> np.ndarray:
        q = self.qpos[:n, self._q : self._q + 7]
        return np.column_stack([q[:, 0], q[:, 1], yaw_from_quat(q[:, 3:7])])

    def scan(self, rows: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scans of the simulations `rows`, whose poses are `poses` (len(rows), 3)."""
        origins = np.empty((len(rows), 1, 3))
        origins[:, 0, :2] = poses[:, :2]
        origins[:, 0, 2] = self.qpos[rows, self._q + 2] + C.SCANNER_HEIGHT
        distance, geom_id = self.batch.ray(
            origins, scanner.ray_directions(poses[:, 2]), None, True, self._body, ids=rows
        )
        return scanner.scan_from_hits(distance, geom_id, self._colours)

    def _start(self, slots: np.ndarray, poses: np.ndarray) -> None:
        """Reset whole MjData rows (warm starts included, so a run never depends on its slot)
        and place the robots at rest."""
        self.batch.reset(slots, stage=mujoco.mjtStage.mjSTAGE_NONE)
        q = self._q
        self.qpos[slots] = self.model.qpos0
        self.qpos[slots, q : q + 3] = np.column_stack(
            [poses[:, :2], np.full(len(slots), self._rest_z)]
        )
        yaw = poses[:, 2]
        self.qpos[slots, q + 3 : q + 7] = np.column_stack(
            [np.cos(yaw / 2), np.zeros(len(slots)), np.zeros(len(slots)), np.sin(yaw / 2)]
        )
        self.qvel[slots] = 0.0
        self.ctrl[slots] = 0.0
        self.batch.forward(slots)

    def run(
        self,
        initial_poses: np.ndarray,
        goal_poses: np.ndarray,
        policy: Policy | None = None,
        noise_seeds: list[np.random.SeedSequence] | None = None,
        on_step: Callable[[int], None] | None = None,
    ) -> Iterator[tuple[int, dict[str, np.ndarray], dict[str, Any]]]:
        """Run every run to its end, yielding `(run, steps, result)` as each finishes.

        Continuous batching: a slot whose run ends takes the next run at once, so the batch stays
        full. Runs finish out of order. `steps` holds the run's per-step arrays (length, ...);
        `result` its length, steps_to_goal (-1 never), reached and final_pose. `policy` None drives
        with the expert itself. `on_step(k)` is called after every control step (k counts them),
        for progress displays.
        """
        n_runs = len(initial_poses)
        if n_runs == 0:
            return
        for pose in initial_poses:
            check_pose(*pose, name="initial pose")
        cfg, T = self.config, self.config.max_steps
        n = min(self.capacity, n_runs)
        expert = Expert(self.expert_config)
        expert.reset(n)
        if policy is not None:
            policy.reset(n)
        rec = {
            "scan_distance": np.empty((T, n, C.SCAN_RAYS), np.float32),
            "scan_colour": np.empty((T, n, C.SCAN_RAYS, 3), np.float32),
            "robot_pose": np.empty((T, n, 3)),
            "goal_pose": np.empty((T, n, 3)),
            "expert_command": np.empty((T, n, 2), np.float32),
            "expert_command_clamped": np.empty((T, n, 2), np.float32),
            "applied_command": np.empty((T, n, 2), np.float32),
            "position_error": np.empty((T, n), np.float32),
            "heading_error": np.empty((T, n), np.float32),
            "goal_reached": np.zeros((T, n), bool),
            "station_contact": np.zeros((T, n), bool),
        }
        run_of = np.full(n, -1)  # run index held by each slot, -1 when empty
        t = np.zeros(n, dtype=np.int64)  # control steps taken by each slot's run
        first_reached = np.full(n, -1, dtype=np.int64)
        goals = np.zeros((n, 3))
        contact = np.zeros(n, bool)
        rngs: list[np.random.Generator | None] = [None] * n
        next_run, steps_done = 0, 0
        distance = np.zeros((n, C.SCAN_RAYS), np.float32)
        colour = np.zeros((n, C.SCAN_RAYS, 3), np.float32)

        def fill(slots: np.ndarray) -> None:
            nonlocal next_run
            slots = slots[: max(0, n_runs - next_run)]
            if len(slots) == 0:
                return
            runs = np.arange(next_run, next_run + len(slots))
            next_run += len(slots)
            run_of[slots], t[slots], first_reached[slots] = runs, 0, -1
            goals[slots], contact[slots] = goal_poses[runs], False
            for slot, run in zip(slots, runs, strict=True):
                rngs[slot] = np.random.default_rng(noise_seeds[run]) if cfg.wheel_noise else None
            expert.reset_slots(slots)
            if policy is not None and hasattr(policy, "reset_slots"):
                policy.reset_slots(slots)
            self._start(slots, initial_poses[runs])

        fill(np.arange(n))
        while (run_of >= 0).any():
            active = run_of >= 0
            rows = np.flatnonzero(active)
            tr = t[rows]
            poses = self.poses(n)
            if len(rows) == n:
                distance, colour = self.scan(rows, poses)
            else:  # rows of empty slots keep stale values; their commands are ignored
                distance[rows], colour[rows] = self.scan(rows, poses[rows])
            pos_err, head_err = pose_errors(poses, goals)
            reached = goal_reached(pos_err, head_err)
            newly = reached & (first_reached < 0) & active
            first_reached[newly] = t[newly]
            raw, clamped = expert(poses, goals, active)
            if policy is None:
                command = clamped.astype(np.float64)
            else:
                obs = BatchObservation(
                    distance, colour, goal_observation(goals), poses, goals, active
                )
                command = np.asarray(policy(obs), np.float64)
                if command.shape != (n, 2) or not np.all(np.isfinite(command[rows])):
                    raise ValueError(
                        f"policy must return finite ({n}, 2) wheel speeds, got {command.shape}"
                    )
                command = np.clip(command, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
            applied = command
            if cfg.wheel_noise:
                applied = command.copy()
                for i in rows:
                    applied[i] *= 1 + rngs[i].uniform(-1, 1, 2) * cfg.wheel_noise
            for key, value in (
                ("scan_distance", distance),
                ("scan_colour", colour),
                ("robot_pose", poses),
                ("goal_pose", goals),
                ("expert_command", raw),
                ("expert_command_clamped", clamped),
                ("applied_command", applied),
                ("position_error", pos_err),
                ("heading_error", head_err),
                ("goal_reached", reached),
                ("station_contact", contact),
            ):
                rec[key][tr, rows] = value[rows]

            self.ctrl[rows[:, None], self._actuators] = applied[rows]
            self.batch.step(rows, nstep=self._substeps)
            contact = self.sensordata[:n, self._contact] > 0
            t[rows] += 1
            steps_done += 1
            if on_step is not None:
                on_step(steps_done)
            done = active & (
                ((first_reached >= 0) & (t - 1 - first_reached >= cfg.steps_after_goal)) | (t >= T)
            )
            finished = np.flatnonzero(done)
            if len(finished):
                final = self.poses(n)
                for slot in finished:
                    length = int(t[slot])
                    steps = {key: value[:length, slot].copy() for key, value in rec.items()}
                    result = {
                        "length": length,
                        "steps_to_goal": int(first_reached[slot]),
                        "reached": bool(first_reached[slot] >= 0),
                        "final_pose": final[slot].copy(),
                    }
                    yield int(run_of[slot]), steps, result
                run_of[finished] = -1
                fill(finished)
