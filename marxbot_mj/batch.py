"""Many runs at once on all cores: MuJoCo 4's batch API steps the simulations on a thread pool.

The policy is called once per control step on the whole batch (`BatchObservation` of N runs in,
(N, 2) wheel speeds out); the expert is evaluated at every visited state whatever the policy, so
learned controllers are compared with it along their own trajectories. Every run is independent
of the others and of the thread count, so one seed reproduces a dataset bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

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
    step: int


class Policy(Protocol):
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


# Per-step records of a batch: name -> (N, max_steps, ...) arrays; see dataset.STEP_KEYS.
Records = dict[str, np.ndarray]


class BatchRunner:
    """Holds one `mujoco.batch.Batch` and runs blocks of up to `capacity` runs on it."""

    def __init__(self, config: RunnerConfig, capacity: int, expert_config: ExpertConfig):
        self.config = config
        self.model = build_model(config.station, rangefinders=False)
        self.capacity = capacity
        self.batch = mujoco.batch.Batch(self.model, capacity, nthread=config.threads, persistent=True)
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
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in (C.LEFT_MOTOR, C.RIGHT_MOTOR)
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

    def run(
        self,
        initial_poses: np.ndarray,
        goal_poses: np.ndarray,
        policy: Policy | None = None,
        noise_seeds: np.ndarray | None = None,
        on_step: Callable[[int], None] | None = None,
    ) -> tuple[Records, dict[str, np.ndarray]]:
        """Run a block of runs to their end. Returns per-step records and per-run results.

        `policy` None drives with the expert itself. Records are time-major, (max_steps, N, ...),
        so each step's write is one contiguous block; rows at and after `length[i]` of run i
        are undefined.
        """
        n = len(initial_poses)
        if not 0 < n <= self.capacity:
            raise ValueError(f"a block holds 1 to {self.capacity} runs, got {n}")
        for pose in initial_poses:
            check_pose(*pose, name="initial pose")
        cfg = self.config
        expert = Expert(self.expert_config)
        expert.reset(n)
        if policy is not None:
            policy.reset(n)
        rngs = [np.random.default_rng(s) for s in noise_seeds] if cfg.wheel_noise else None

        self.batch.reset()
        self.qpos[:n] = self.model.qpos0
        q = self._q
        self.qpos[:n, q : q + 3] = np.column_stack([initial_poses[:, :2], np.full(n, self._rest_z)])
        yaw = initial_poses[:, 2]
        self.qpos[:n, q + 3 : q + 7] = np.column_stack(
            [np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)]
        )
        self.qvel[:n] = 0.0
        self.ctrl[:n] = 0.0
        ids = np.arange(n)
        self.batch.forward(ids)

        T = cfg.max_steps
        rec: Records = {
            "scan_distance": np.empty((T, n, C.SCAN_RAYS), np.float32),
            "scan_colour": np.empty((T, n, C.SCAN_RAYS, 3), np.float32),
            "robot_pose": np.empty((T, n, 3)),
            "expert_command": np.empty((T, n, 2), np.float32),
            "expert_command_clamped": np.empty((T, n, 2), np.float32),
            "applied_command": np.empty((T, n, 2), np.float32),
            "position_error": np.empty((T, n), np.float32),
            "heading_error": np.empty((T, n), np.float32),
            "goal_reached": np.zeros((T, n), bool),
            "station_contact": np.zeros((T, n), bool),
        }
        length = np.full(n, T, dtype=np.int64)
        first_reached = np.full(n, -1, dtype=np.int64)
        active = np.ones(n, dtype=bool)
        goal_obs = goal_observation(goal_poses)
        contact = np.zeros(n, bool)
        for t in range(T):
            rows = np.flatnonzero(active)
            poses = self.poses(n)
            distance = rec["scan_distance"][t]
            colour = rec["scan_colour"][t]
            distance[rows], colour[rows] = self.scan(rows, poses[rows])
            pos_err, head_err = pose_errors(poses, goal_poses)
            reached = goal_reached(pos_err, head_err)
            newly = reached & (first_reached < 0) & active
            first_reached[newly] = t
            raw, clamped = expert(poses, goal_poses, active)
            if policy is None:
                command = clamped.astype(np.float64)
            else:
                obs = BatchObservation(distance, colour, goal_obs, poses, goal_poses, active, t)
                command = np.clip(np.asarray(policy(obs), np.float64), -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
                if command.shape != (n, 2) or not np.all(np.isfinite(command[active])):
                    raise ValueError(f"policy must return finite (N, 2) wheel speeds, got {command.shape}")
            applied = command.copy()
            if rngs is not None:
                for i in np.flatnonzero(active):
                    applied[i] *= 1 + rngs[i].uniform(-1, 1, 2) * cfg.wheel_noise
            for key, value in (
                ("robot_pose", poses), ("expert_command", raw), ("expert_command_clamped", clamped),
                ("applied_command", applied), ("position_error", pos_err),
                ("heading_error", head_err), ("goal_reached", reached), ("station_contact", contact),
            ):
                rec[key][t] = value

            self.ctrl[rows[:, None], self._actuators] = applied[rows]
            self.batch.step(rows, nstep=self._substeps)
            contact = self.sensordata[:n, self._contact] > 0
            done = active & (first_reached >= 0) & (t - first_reached >= cfg.steps_after_goal)
            length[done] = t + 1
            active &= ~done
            if on_step is not None:
                on_step(int(active.sum()))
            if not active.any():
                break
        final = self.poses(n)
        runs = {
            "length": length,
            "steps_to_goal": first_reached.astype(np.int32),
            "reached": first_reached >= 0,
            "final_pose": final,
        }
        return rec, runs
