"""Many runs at once on all cores: MuJoCo 4's batch API steps the simulations on a thread pool.

The policy is called once per control step on a whole batch (`BatchObservation` of N runs in,
(N, 2) wheel speeds out); the expert is evaluated at every visited state whatever the policy, so
learned controllers are compared with it along their own trajectories. Every run is independent
of the others, of its slot and of the thread count, so one seed reproduces a dataset bit for bit.

With two or more threads the slots are split into two lanes, each a batch driven by its own
Python thread: MuJoCo releases the GIL while it steps and casts rays, so one lane's Python
(expert, policy, bookkeeping) runs while the other lane's physics does, and the cores stay busy.
"""

from __future__ import annotations

import copy
import os
import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import mujoco.batch
import numpy as np

from marxbot_mj import constants as C
from marxbot_mj import scanner
from marxbot_mj.expert import Expert, ExpertConfig
from marxbot_mj.model import build_model, build_static_model, resting_height
from marxbot_mj.physics import check_pose, yaw_from_quat
from marxbot_mj.tasks import goal_observation, goal_reached, pose_errors


@dataclass(frozen=True)
class BatchObservation:
    """What a policy sees at one control step, for N runs."""

    scan_distance: np.ndarray  # (N, 180) float32, m
    scan_colour: np.ndarray  # (N, 180, 3) uint8, RGB
    goal: np.ndarray  # (N, 4) float32, (x, y, cos yaw, sin yaw) station frame
    robot_pose: np.ndarray  # (N, 3) privileged true pose, for omniscient policies only
    goal_pose: np.ndarray  # (N, 3)
    active: np.ndarray  # (N,) bool: runs still going; others' outputs are ignored


class Policy(Protocol):
    """Drives N slots. `reset(n)` once per batch; an optional `reset_slots(slots)` is called when
    new runs start in those slots (for policies with per-run state).

    With two lanes, the second lane drives a deep copy (`copy.deepcopy`) of the policy, reset
    for its own slots, from its own thread: the two are called concurrently and share no state.
    """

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


_NOWHERE = np.array([0.0, 0.0, 1e3])  # padding rays start here and point up: they hit nothing
_UP = np.array([0.0, 0.0, 1.0])


class Lane:
    """`capacity` simulations in one persistent `mujoco.batch.Batch` on `nthread` threads, and a
    batch of the robot-free scene (`build_static_model`) to cast their scans in.

    Scans cast only the rays that can reach the station (`scanner.rays_in_reach`, ~1 in 7), all
    of them at once split over the threads; the others are misses without casting.
    """

    def __init__(
        self, model: mujoco.MjModel, static_model: mujoco.MjModel, capacity: int, nthread: int
    ):
        self.model, self.capacity = model, capacity
        nthread = nthread or os.cpu_count() or 1  # 0: all cores, as mujoco.batch takes it
        self.batch = mujoco.batch.Batch(model, capacity, nthread=nthread, persistent=True)
        self.ray_batch = mujoco.batch.Batch(static_model, nthread, nthread=nthread)
        self._reach = scanner.reach_radius(static_model)
        m = model
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, C.ROOT_JOINT)
        self._q = m.jnt_qposadr[root]
        self.contact_adr = m.sensor_adr[
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)
        ]
        self.actuators = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
            for n in (C.LEFT_MOTOR, C.RIGHT_MOTOR)
        ]
        self.substeps = int(round(C.CONTROL_TIMESTEP / m.opt.timestep))
        self._rest_z = resting_height(m)
        self._colours = scanner.geom_colours(static_model)
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self.sensordata = self.batch.bind("sensordata")

    def poses(self, n: int) -> np.ndarray:
        q = self.qpos[:n, self._q : self._q + 7]
        return np.column_stack([q[:, 0], q[:, 1], yaw_from_quat(q[:, 3:7])])

    def scan(self, rows: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scans of the simulations `rows`, whose poses are `poses` (len(rows), 3)."""
        distance = np.full((len(rows), C.SCAN_RAYS), -1.0)
        geom_id = np.full((len(rows), C.SCAN_RAYS), -1, dtype=np.int32)
        robot, ray = scanner.rays_in_reach(poses, self._reach)
        if len(robot):
            origins = np.empty((len(robot), 3))
            origins[:, :2] = poses[robot, :2]
            origins[:, 2] = self.qpos[rows[robot], self._q + 2] + C.SCANNER_HEIGHT
            directions = scanner.ray_directions_of(poses[:, 2], robot, ray)
            distance[robot, ray], geom_id[robot, ray] = self._cast(origins, directions)
        return scanner.scan_from_hits(distance, geom_id, self._colours)

    def _cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Hits of K rays, cast in equal shares by the ray batch's simulations (one a thread)."""
        k, sims = len(origins), self.ray_batch.nsim
        share = -(-k // sims)
        points, vectors = np.tile(_NOWHERE, (sims * share, 1)), np.tile(_UP, (sims * share, 1))
        points[:k], vectors[:k] = origins, directions
        distance, geom_id = self.ray_batch.ray(
            points.reshape(sims, share, 3), vectors.reshape(sims, share, 3), None, True, -1
        )
        return distance.reshape(-1)[:k], geom_id.reshape(-1)[:k]

    def start(self, slots: np.ndarray, poses: np.ndarray) -> None:
        """Reset whole MjData rows (warm starts included, so a run never depends on its slot)
        and place the robots at rest."""
        self.batch.reset(slots, stage=mujoco.mjtStage.mjSTAGE_NONE)
        q, zeros = self._q, np.zeros(len(slots))
        self.qpos[slots] = self.model.qpos0
        self.qpos[slots, q : q + 3] = np.column_stack([poses[:, :2], zeros + self._rest_z])
        yaw = poses[:, 2]
        self.qpos[slots, q + 3 : q + 7] = np.column_stack(
            [np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)]
        )
        self.qvel[slots] = 0.0
        self.ctrl[slots] = 0.0
        self.batch.forward(slots)


def lane_layout(capacity: int, threads: int) -> list[tuple[int, int]]:
    """(capacity, nthread) of each lane: two lanes sharing the threads when there are two or
    more threads (more lanes would only contend for the GIL), else one."""
    threads = threads or os.cpu_count() or 1
    if threads < 2 or capacity < 2:
        return [(capacity, threads)]
    half = capacity // 2
    return [(capacity - half, threads - threads // 2), (half, threads // 2)]


_DONE = object()


class BatchRunner:
    """Runs blocks of runs on `capacity` slots, split into lanes (see the module docstring)."""

    def __init__(self, config: RunnerConfig, capacity: int, expert_config: ExpertConfig):
        self.config = config
        self.model = build_model(config.station, rangefinders=False)
        static = build_static_model(config.station)
        self.capacity = capacity
        self.expert_config = expert_config
        self.lanes = [
            Lane(self.model, static, cap, nthread)
            for cap, nthread in lane_layout(capacity, config.threads)
        ]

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
        full. Runs finish out of order; lane k takes runs k, k + lanes, ... so both lanes finish
        early runs first. `steps` holds the run's per-step arrays (length, ...); `result` its
        length, steps_to_goal (-1 never), reached and final_pose. `policy` None drives with the
        expert itself. `on_step(samples)` is called with the control steps simulated so far, for
        progress displays.
        """
        n_runs = len(initial_poses)
        if n_runs == 0:
            return
        for pose in initial_poses:
            check_pose(*pose, name="initial pose")
        lanes = self.lanes[:n_runs]
        policies = [policy] + [copy.deepcopy(policy) for _ in lanes[1:]]
        samples = [0] * len(lanes)
        stop = threading.Event()
        drives = [
            _drive(
                lane,
                self.config,
                Expert(self.expert_config),
                runs,
                initial_poses,
                goal_poses,
                lane_policy,
                noise_seeds,
                samples,
                k,
                stop,
            )
            for k, (lane, lane_policy) in enumerate(zip(lanes, policies, strict=True))
            if len(runs := np.arange(k, n_runs, len(lanes)))
        ]
        if len(drives) == 1:  # one lane: no thread, so tracebacks and Ctrl-C stay simple
            for item in drives[0]:
                yield item
                if on_step is not None:
                    on_step(sum(samples))
            return
        yield from _interleave(drives, stop, lambda: on_step and on_step(sum(samples)))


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
    lane: Lane,
    cfg: RunnerConfig,
    expert: Expert,
    runs: np.ndarray,
    initial_poses: np.ndarray,
    goal_poses: np.ndarray,
    policy: Policy | None,
    noise_seeds: list[np.random.SeedSequence] | None,
    samples: list[int],
    lane_index: int,
    stop: threading.Event,
) -> Iterator[tuple[int, dict[str, np.ndarray], dict[str, Any]]]:
    """The continuous-batching loop of one lane over `runs` (indices into the pose arrays)."""
    T = cfg.max_steps
    n = min(lane.capacity, len(runs))
    expert.reset(n)
    if policy is not None:
        policy.reset(n)
    rec = {
        "scan_distance": np.empty((T, n, C.SCAN_RAYS), np.float32),
        "scan_colour": np.empty((T, n, C.SCAN_RAYS, 3), np.uint8),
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
    next_run = 0
    distance = np.zeros((n, C.SCAN_RAYS), np.float32)
    colour = np.zeros((n, C.SCAN_RAYS, 3), np.uint8)

    def fill(slots: np.ndarray) -> None:
        nonlocal next_run
        slots = slots[: max(0, len(runs) - next_run)]
        if len(slots) == 0:
            return
        new = runs[next_run : next_run + len(slots)]
        next_run += len(slots)
        run_of[slots], t[slots], first_reached[slots] = new, 0, -1
        goals[slots], contact[slots] = goal_poses[new], False
        for slot, run in zip(slots, new, strict=True):
            rngs[slot] = np.random.default_rng(noise_seeds[run]) if cfg.wheel_noise else None
        expert.reset_slots(slots)
        if policy is not None and hasattr(policy, "reset_slots"):
            policy.reset_slots(slots)
        lane.start(slots, initial_poses[new])

    fill(np.arange(n))
    while (run_of >= 0).any() and not stop.is_set():
        active = run_of >= 0
        rows = np.flatnonzero(active)
        tr = t[rows]
        full = len(rows) == n
        poses = lane.poses(n)
        if full:
            distance, colour = lane.scan(rows, poses)
        else:  # rows of empty slots keep stale values; their commands are ignored
            distance[rows], colour[rows] = lane.scan(rows, poses[rows])
        pos_err, head_err = pose_errors(poses, goals)
        reached = goal_reached(pos_err, head_err)
        newly = reached & (first_reached < 0) & active
        first_reached[newly] = t[newly]
        raw, clamped = expert(poses, goals, active)
        if policy is None:
            command = clamped.astype(np.float64)
        else:
            obs = BatchObservation(distance, colour, goal_observation(goals), poses, goals, active)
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
            rec[key][tr, rows] = value if full else value[rows]

        lane.ctrl[rows[:, None], lane.actuators] = applied[rows]
        lane.batch.step(rows, nstep=lane.substeps)
        contact = lane.sensordata[:n, lane.contact_adr] > 0
        t[rows] += 1
        samples[lane_index] += len(rows)
        done = active & (
            ((first_reached >= 0) & (t - 1 - first_reached >= cfg.steps_after_goal)) | (t >= T)
        )
        finished = np.flatnonzero(done)
        if len(finished):
            final = lane.poses(n)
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
