"""Today's simulation backend: MuJoCo 4's `mujoco.batch`, many simulations on a thread pool."""

from __future__ import annotations

import os

import mujoco
import mujoco.batch
import numpy as np

from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import yaw_from_quat
from marxbot_mj.world.scanner import Scanner
from marxbot_mj.world.scene import resting_height


class MujocoBatchBackend:
    """`capacity` simulations in one persistent `mujoco.batch.Batch` on `nthread` threads (0:
    all cores); their scans cast by a `Scanner` in the robot-free scene on as many threads."""

    def __init__(
        self, model: mujoco.MjModel, static_model: mujoco.MjModel, capacity: int, nthread: int
    ):
        self.model, self.capacity = model, capacity
        nthread = nthread or os.cpu_count() or 1
        self.batch = mujoco.batch.Batch(model, capacity, nthread=nthread, persistent=True)
        self.scanner = Scanner(static_model, nthread)
        m = model
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, C.ROOT_JOINT)
        self._q = m.jnt_qposadr[root]
        self._contact = m.sensor_adr[
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)
        ]
        self._actuators = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
            for n in (C.LEFT_MOTOR, C.RIGHT_MOTOR)
        ]
        self.substeps = int(round(C.CONTROL_TIMESTEP / m.opt.timestep))
        self._rest_z = resting_height(m)
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self.sensordata = self.batch.bind("sensordata")
        if m.nmocap:  # distractors (`world.variants`), placed per run
            self.mocap_pos = self.batch.bind("mocap_pos")
            self.mocap_quat = self.batch.bind("mocap_quat")

    @classmethod
    def lanes(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None = None,
    ) -> list[MujocoBatchBackend]:
        """Two lanes sharing the threads (`lane_layout`): one lane's Python runs while the
        other's MuJoCo, which releases the GIL, steps."""
        return [cls(model, static_model, c, n) for c, n in lane_layout(capacity, threads)]

    @classmethod
    def single(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None = None,
    ) -> MujocoBatchBackend:
        """All `capacity` simulations in one batch on all `threads` (0: all cores)."""
        return cls(model, static_model, capacity, threads)

    def describe(self) -> dict[str, str]:
        return {"device": "cpu"}

    def reset(self, rows: np.ndarray, poses: np.ndarray) -> None:
        """Reset whole MjData rows (warm starts included, so a run never depends on its row)
        and place the robots at rest."""
        self.batch.reset(rows, stage=mujoco.mjtStage.mjSTAGE_NONE)
        q, zeros = self._q, np.zeros(len(rows))
        self.qpos[rows] = self.model.qpos0
        self.qpos[rows, q : q + 3] = np.column_stack([poses[:, :2], zeros + self._rest_z])
        yaw = poses[:, 2]
        self.qpos[rows, q + 3 : q + 7] = np.column_stack(
            [np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)]
        )
        self.qvel[rows] = 0.0
        self.ctrl[rows] = 0.0
        self.batch.forward(rows)

    def place(self, rows: np.ndarray, positions: np.ndarray, quaternions: np.ndarray) -> None:
        """Put the mocap bodies of `rows` at (K, nmocap, 3) and (K, nmocap, 4), after `reset`."""
        self.mocap_pos[rows], self.mocap_quat[rows] = positions, quaternions
        self.batch.forward(rows)

    def step(self, rows: np.ndarray, commands: np.ndarray) -> None:
        self.ctrl[rows[:, None], self._actuators] = commands
        self.batch.step(rows, nstep=self.substeps)

    def poses(self, n: int) -> np.ndarray:
        q = self.qpos[:n, self._q : self._q + 7]
        return np.column_stack([q[:, 0], q[:, 1], yaw_from_quat(q[:, 3:7])])

    def scan(
        self, rows: np.ndarray, poses: np.ndarray, colour_range: float = C.SCAN_RANGE
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.scanner.scan(poses, self.qpos[rows, self._q + 2], colour_range)

    def contacts(self, n: int) -> np.ndarray:
        return self.sensordata[:n, self._contact] > 0


def lane_layout(capacity: int, threads: int) -> list[tuple[int, int]]:
    """(capacity, nthread) of each lane: two lanes sharing the threads when there are two or
    more threads (more lanes would only contend for the GIL), else one."""
    threads = threads or os.cpu_count() or 1
    if threads < 2 or capacity < 2:
        return [(capacity, threads)]
    half = capacity // 2
    return [(capacity - half, threads - threads // 2), (half, threads // 2)]
