"""dm_control Physics for the marXbot scene, with read-only helpers named after the domain."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper

from marxbot_mj.world import constants as C
from marxbot_mj.world import variants
from marxbot_mj.world.geometry import yaw_from_quat
from marxbot_mj.world.scanner import Scanner
from marxbot_mj.world.scene import build_model, build_static_model, resting_height
from marxbot_mj.world.stations import check_poses, identify


class Physics(dm_mujoco.Physics):
    """The scene with one marXbot. Poses are (x, y, yaw) in the station (= world) frame."""

    @classmethod
    def load(
        cls,
        station: str = "mono",
        *,
        rangefinders: bool = True,
        substeps: int = C.SUBSTEPS,
        variant: variants.Variant | None = None,
    ) -> Physics:
        """The scene with `station`. Without `rangefinders` its model is the batched runner's
        (`build_model(station, rangefinders=False)`): the 180 MJCF rangefinder sensors, which
        MuJoCo would evaluate on every substep, are left out; `scan()` never reads them."""
        model = build_model(station, rangefinders=rangefinders, substeps=substeps, variant=variant)
        return cls.from_model(wrapper.MjModel(model))

    def _ids(self) -> dict[str, int]:
        # Looked up once per physics; dm_control reloads keep the same model layout.
        if not hasattr(self, "_id_cache"):
            m = self.model.ptr
            obj = mujoco.mjtObj
            self._id_cache = {
                "body": mujoco.mj_name2id(m, obj.mjOBJ_BODY, C.ROBOT_BODY),
                "root_qpos": m.jnt_qposadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, C.ROOT_JOINT)],
                "root_qvel": m.jnt_dofadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, C.ROOT_JOINT)],
            }
            self._rest_z = resting_height(m)
            self._pose_key, self._pose = b"", np.zeros(3)
            # The runner's scanner, so that both scan alike to the bit (a copy of this physics
            # made by dm_control keeps the model, so the station is known by its colours).
            geoms = [mujoco.mj_name2id(m, obj.mjOBJ_GEOM, name) for name in C.STATION_GEOMS]
            station = identify(m.mat_rgba[m.geom_matid[geoms], :3])
            scaled = variants.Variant(scale=variants.scale_of(m))  # the model's own station
            self._scanner = Scanner(build_static_model(station.name, variant=scaled))
        return self._id_cache

    def robot_pose(self) -> np.ndarray:
        """(3,) x, y (m), yaw (rad)."""
        ids = self._ids()
        qpos = self.data.qpos[ids["root_qpos"] : ids["root_qpos"] + 7]
        # A dm_env step asks for the pose several times: it is a function of the root's qpos
        # alone, so it is kept with those exact bytes and computed again when they change.
        key = qpos.tobytes()
        if key != self._pose_key:
            self._pose = np.array([qpos[0], qpos[1], float(yaw_from_quat(qpos[3:7]))])
            self._pose_key = key
        return self._pose.copy()

    def set_robot_pose(self, x: float, y: float, yaw: float) -> None:
        """Place the robot level on the floor at rest; raises ValueError for a pose off it."""
        check_poses(np.array([x, y, yaw]))
        ids = self._ids()
        q = ids["root_qpos"]
        self.data.qpos[q : q + 7] = [
            x,
            y,
            self._rest_z,
            math.cos(yaw / 2),
            0.0,
            0.0,
            math.sin(yaw / 2),
        ]
        self.data.qvel[:] = 0.0
        self.data.act[:] = 0.0
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model.ptr, self.data.ptr)

    def place_mocap(self, positions: np.ndarray, quaternions: np.ndarray) -> None:
        """Put the mocap bodies (distractors: `world.variants`) at (nmocap, 3), (nmocap, 4)."""
        self.data.mocap_pos[:], self.data.mocap_quat[:] = positions, quaternions
        mujoco.mj_forward(self.model.ptr, self.data.ptr)

    def wheel_speeds(self) -> np.ndarray:
        """(2,) left, right rim speeds (m/s) measured at the wheel joints."""
        return self.named.data.qvel[[C.LEFT_WHEEL_JOINT, C.RIGHT_WHEEL_JOINT]] * C.WHEEL_RADIUS

    def robot_height(self) -> float:
        return float(self.data.qpos[self._ids()["root_qpos"] + 2])

    def robot_tilt(self) -> float:
        """Angle (rad) between the robot's up axis and the world's."""
        zz = self.data.xmat[self._ids()["body"]][8]
        return float(math.acos(min(1.0, max(-1.0, zz))))

    def touches_station(self) -> bool:
        """Whether the robot touched the station in the last substep (contact sensor)."""
        return bool(self.named.data.sensordata[C.STATION_CONTACT_SENSOR][0] > 0)

    def scan(
        self, colour_range: float = C.SCAN_RANGE, mount_yaw: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The scanner's readings: distance (180,) float32 in m, colour (180, 3) uint8 RGB (of
        surfaces within `colour_range`: see `scanner.scan_from_hits`), the scanner's mount
        yawed by `mount_yaw` (rad) from the robot's heading."""
        self._ids()
        pose = self.robot_pose()[None]
        if mount_yaw:
            pose = pose.copy()
            pose[0, 2] += mount_yaw
        distance, colour = self._scanner.scan(pose, np.array([self.robot_height()]), colour_range)
        return distance[0], colour[0]
