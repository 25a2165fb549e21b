"""Loads the MJCF scene (mjcf/scene.xml) with a registered station (`world.stations`)."""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np

from marxbot_mj.world import constants as C
from marxbot_mj.world import stations, variants
from marxbot_mj.world.assets import mjcf_dir


def build_spec(station: str = "mono") -> mujoco.MjSpec:
    """The scene with the station called `station` (its file in place of the reference one,
    its parts painted with its material, if it names one) and one marXbot."""
    chosen = stations.get(station)
    scene_file = mjcf_dir() / "scene.xml"
    if chosen.path == mjcf_dir() / stations.REFERENCE_FILE:
        scene = mujoco.MjSpec.from_file(str(scene_file))
    else:
        text = scene_file.read_text().replace(
            f'file="{stations.REFERENCE_FILE}"', f'file="{chosen.path.name}"'
        )
        files = {p.name: p.read_bytes() for p in mjcf_dir().glob("*.xml")}
        scene = mujoco.MjSpec.from_string(
            text, {**files, chosen.path.name: chosen.path.read_bytes()}
        )
    if chosen.material is not None:
        for name in C.STATION_GEOMS:
            scene.geom(name).material = chosen.material
    return scene


def build_model(
    station: str = "mono",
    *,
    rangefinders: bool = True,
    substeps: int = C.SUBSTEPS,
    variant: variants.Variant | None = None,
) -> mujoco.MjModel:
    """The compiled scene. Without `rangefinders` the 180 MJCF rangefinder sensors are left out:
    the batched runner casts the scan itself once per control step instead of every substep.
    `substeps`: physics steps per control step (the timestep is the control step over it).
    `variant`: the station scaled and the distractors' bodies (`variants.Variant`)."""
    spec = build_spec(station)
    variants.apply(spec, variant)
    if substeps != C.SUBSTEPS:  # the default keeps the MJCF's own timestep, bit for bit
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        spec.option.timestep = C.CONTROL_TIMESTEP / substeps
    if not rangefinders:
        for sensor in list(spec.sensors):
            if sensor.type == mujoco.mjtSensor.mjSENS_RANGEFINDER:
                spec.delete(sensor)
    return spec.compile()


def build_static_model(
    station: str = "mono", *, variant: variants.Variant | None = None
) -> mujoco.MjModel:
    """The scene without the robot: only what the scanner's rays can hit, which never moves.

    Rays cast in it give the same hits as in the full scene with the robot excluded, and
    need no kinematics of the robot, so every scan is cast in it (`scanner.Scanner`). A
    variant's station is scaled here; its distractors are cast apart (`variants`).
    """
    spec = build_spec(station)
    variants.apply(spec, variant, robot=False)
    spec.delete(spec.body(C.ROBOT_BODY))
    for element in [*spec.sensors, *spec.actuators]:  # all of them refer to the robot
        spec.delete(element)
    return spec.compile()


def model_hash(model: mujoco.MjModel) -> str:
    """SHA-256 of the compiled model's MJB: names the exact physics a dataset was made with."""
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return hashlib.sha256(buffer.tobytes()).hexdigest()


def resting_height(model: mujoco.MjModel) -> float:
    """Height of the robot's root when it rests on the floor (contacts are soft, so below 0)."""
    data = mujoco.MjData(model)
    root = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, C.ROOT_JOINT)]
    data.qpos[root : root + 2] = (C.FLOOR_HALF_SIZE - 1.0, C.FLOOR_HALF_SIZE - 1.0)  # clear of all
    for _ in range(int(round(0.5 / model.opt.timestep))):
        mujoco.mj_step(model, data)
    return float(data.qpos[root + 2])
