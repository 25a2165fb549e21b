"""A MuJoCo Warp backend (`mujoco_warp`): the `capacity` simulations are the worlds of one
batched `mujoco_warp.Data`, stepped together by Warp kernels (on a GPU, or on Warp's CPU device).

Same interface as `mujoco_backend.MujocoBatchBackend` (`backend.SimulationBackend`), the same
MJCF model and the same wheel actuators, so the same commands drive the same physics, up to
float32 (Warp) against float64 (MuJoCo): docs/WARP.md gives the measured agreement. The scan is
cast once per control step for all worlds in one batched `mujoco_warp.rays` call in the
robot-free scene (`build_static_model`), as `scanner.Scanner` does on the CPU, and its hits
become readings by `scanner.scan_from_hits` with the colours of `scanner.geom_colours`: one
definition of both for the two backends.

Install with the `gpu` extra (`pip install '.[gpu]'`). Warp compiles its kernels on first use
(cached on disk afterwards): the first `reset`/`step`/`scan` is slow, see `warm_up`.
"""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp
from mujoco_warp._src.types import vec6  # the type of `rays`' geomgroup (not re-exported)

from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import yaw_from_quat
from marxbot_mj.world.scanner import geom_colours, ray_directions, scan_from_hits
from marxbot_mj.world.scene import resting_height

# Warp's banner and its line per kernel module loaded would drown the progress bars.
wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING


# Per-world state that a step changes and the next step reads, with the contact sensor's
# reading: what a world left out of `step(rows, ...)` gets back after the (all-world) step.
_KEPT = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "sensordata")

# Contacts and constraint rows allocated per world: the robot at rest on the floor has 4
# contacts (two wheels, two casters) and 10 constraint rows, a few more against the station.
NCONMAX, NJMAX = 64, 256


class WarpBackend:
    """`capacity` simulations as the `nworld` worlds of one `mujoco_warp.Data` on `device`
    (a Warp device name: "cpu", "cuda:0"; None: Warp's default). `deterministic` turns on all
    of mujoco_warp's determinism features (`DeterminismType.ALL`: sorted contacts, canonical
    constraint rows, order-invariant atomic sums), meant for bit-equal repeats on a GPU (not
    measured); the CPU device repeats to the bit without them (docs/WARP.md)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        device: str | None = None,
        nconmax: int = NCONMAX,
        njmax: int = NJMAX,
        deterministic: bool = False,
    ):
        self.model, self.capacity = model, capacity
        if model.nmocap:  # distractors' bodies are placed per run (world/variants.py)
            raise ValueError(
                "the warp backend cannot place distractors per run: play episodes with "
                "--distractors on the mujoco backend (docs/ROBUSTNESS.md)"
            )
        self.device = wp.get_device(device)
        m = model
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, C.ROOT_JOINT)
        self._q = int(m.jnt_qposadr[root])
        self._contact = int(
            m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)]
        )
        self._actuators = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
            for n in (C.LEFT_MOTOR, C.RIGHT_MOTOR)
        ]
        self.substeps = int(round(C.CONTROL_TIMESTEP / m.opt.timestep))
        self._rest_z = resting_height(m)
        self.colours = geom_colours(static_model)
        with wp.ScopedDevice(self.device):
            data = mujoco.MjData(m)
            mujoco.mj_forward(m, data)
            self.m = mjw.put_model(m)
            if deterministic:
                self.m.opt.deterministic = int(mjw.DeterminismType.ALL)
            self.d = mjw.put_data(m, data, nworld=capacity, nconmax=nconmax, njmax=njmax)
            # The robot-free scene, one world per simulation (its geoms never move, so its
            # kinematics are computed once, here): a world's rays meet only its own geoms.
            static_data = mujoco.MjData(static_model)
            mujoco.mj_forward(static_model, static_data)
            self.ms = mjw.put_model(static_model)
            self.ds = mjw.put_data(static_model, static_data, nworld=capacity)
            shape = (capacity, C.SCAN_RAYS)
            self._pnt = wp.zeros(shape, dtype=wp.vec3)
            self._vec = wp.zeros(shape, dtype=wp.vec3)
            self._dist = wp.zeros(shape, dtype=float)
            self._geomid = wp.zeros(shape, dtype=int)
            self._normal = wp.zeros(shape, dtype=wp.vec3)
            self._bodyexclude = wp.full(C.SCAN_RAYS, -1, dtype=int)
            self._mask = wp.zeros(capacity, dtype=bool)
        self._geomgroup = vec6(-1, -1, -1, -1, -1, -1)  # every group, as mj_ray's None
        self._origins = np.zeros((capacity, C.SCAN_RAYS, 3), np.float32)
        self._origins[:, :, 2] = 1e3  # rows not scanned: rays from high above, pointing up
        self._directions = np.zeros((capacity, C.SCAN_RAYS, 3), np.float32)
        self._directions[:, :, 2] = 1.0

    # --- the interface ---------------------------------------------------------------------

    @classmethod
    def lanes(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None = None,
    ) -> list[WarpBackend]:
        """One lane of all `capacity` worlds (Warp batches them itself; `threads` unused), its
        kernels compiled or loaded here, so that a runner's first step is not the one to wait."""
        return [cls.single(model, static_model, capacity, threads, device)]

    @classmethod
    def single(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None = None,
    ) -> WarpBackend:
        """All `capacity` simulations in one backend, warmed up (`warm_up`)."""
        backend = cls(model, static_model, capacity, device)
        backend.warm_up()
        return backend

    def describe(self) -> dict[str, str]:
        """The device by its alias ('cpu', 'cuda:0') and, where it is a GPU, its model."""
        out = {"device": self.device.alias}
        return out if self.device.is_cpu else {**out, "device_model": self.device.name}

    def reset(self, rows: np.ndarray, poses: np.ndarray) -> None:
        """Reset whole worlds `rows` (warm starts included) and place their robots at rest."""
        rows = np.asarray(rows, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64).reshape(len(rows), 3)
        with wp.ScopedDevice(self.device):
            mask = np.zeros(self.capacity, bool)
            mask[rows] = True
            self._mask.assign(mask)
            mjw.reset_data(self.m, self.d, reset=self._mask)
            qpos = self.d.qpos.numpy()
            q, zeros = self._q, np.zeros(len(rows))
            qpos[rows] = self.model.qpos0
            qpos[rows, q : q + 3] = np.column_stack([poses[:, :2], zeros + self._rest_z])
            yaw = poses[:, 2]
            qpos[rows, q + 3 : q + 7] = np.column_stack(
                [np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)]
            )
            self.d.qpos.assign(qpos)
            # forward() runs on every world: the others keep their sensor readings of their
            # last substep (their state is untouched: forward writes no warm start).
            others = ~mask
            kept = self.d.sensordata.numpy()[others] if others.any() else None
            mjw.forward(self.m, self.d)
            if kept is not None:
                sensordata = self.d.sensordata.numpy()
                sensordata[others] = kept
                self.d.sensordata.assign(sensordata)

    def step(self, rows: np.ndarray, commands: np.ndarray) -> None:
        """One control step of `rows`. Warp steps every world; those not in `rows` get their
        state back afterwards, so only `rows` move on."""
        rows = np.asarray(rows, dtype=np.int64)
        with wp.ScopedDevice(self.device):
            ctrl = self.d.ctrl.numpy()
            ctrl[rows[:, None], self._actuators] = commands
            self.d.ctrl.assign(ctrl)
            others = np.ones(self.capacity, bool)
            others[rows] = False
            kept = {k: getattr(self.d, k).numpy()[others] for k in _KEPT} if others.any() else None
            for _ in range(self.substeps):
                mjw.step(self.m, self.d)
            if kept is not None:
                for k, value in kept.items():
                    array = getattr(self.d, k)
                    full = array.numpy()
                    full[others] = value
                    array.assign(full)

    def poses(self, n: int) -> np.ndarray:
        q = self.d.qpos.numpy()[:n, self._q : self._q + 7].astype(np.float64)
        return np.column_stack([q[:, 0], q[:, 1], yaw_from_quat(q[:, 3:7])])

    def scan(
        self, rows: np.ndarray, poses: np.ndarray, colour_range: float = C.SCAN_RANGE
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scans of the robots of `rows` from `poses`: their rays are cast from worlds
        0 .. K - 1 of the robot-free scene (all alike), the other worlds' rays point up into
        nothing; all in one `rays` call."""
        rows = np.asarray(rows, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64).reshape(len(rows), 3)
        k = len(rows)
        heights = self.d.qpos.numpy()[rows, self._q + 2]
        self._origins[:k, :, 0] = poses[:, None, 0]
        self._origins[:k, :, 1] = poses[:, None, 1]
        self._origins[:k, :, 2] = (heights + C.SCANNER_HEIGHT)[:, None]
        self._directions[:k] = ray_directions(poses[:, 2])
        with wp.ScopedDevice(self.device):
            self._pnt.assign(self._origins)
            self._vec.assign(self._directions)
            mjw.rays(
                self.ms, self.ds, self._pnt, self._vec, self._geomgroup, True,
                self._bodyexclude, self._dist, self._geomid, self._normal,
            )  # fmt: skip
            distance = self._dist.numpy()[:k].astype(np.float64)
            geom_id = self._geomid.numpy()[:k]
        self._origins[:k, :, :2] = 0.0  # back to padding rays for the next call
        self._origins[:k, :, 2] = 1e3
        self._directions[:k] = (0.0, 0.0, 1.0)
        return scan_from_hits(distance, geom_id, self.colours, colour_range)

    def contacts(self, n: int) -> np.ndarray:
        return self.d.sensordata.numpy()[:n, self._contact] > 0

    # --- Warp specifics ------------------------------------------------------------------

    def warm_up(self) -> None:
        """Compile (or load from Warp's cache) every kernel the interface uses, leaving the
        simulations as they were: time this apart from the simulation."""
        rows = np.arange(self.capacity)
        kept = {k: getattr(self.d, k).numpy().copy() for k in _KEPT}
        clear = C.FLOOR_HALF_SIZE - 1.0  # a pose clear of the station
        self.reset(rows, np.tile([clear, clear, 0.0], (self.capacity, 1)))
        self.step(rows, np.zeros((self.capacity, 2)))
        self.step(rows[:1], np.zeros((1, 2)))  # the partial-step path
        self.scan(rows, self.poses(self.capacity))
        with wp.ScopedDevice(self.device):
            for k, value in kept.items():
                getattr(self.d, k).assign(value)
