"""Tests of the MJCF model (mjcf/*.xml, marxbot_mj.world.scene, marxbot_mj.world.constants).

Every MJCF name Python uses exists, the generated scanner block is current, the scanner sites
follow the index convention, the dimensions and colours are those of docs/PAPER.md,
and the model compiles from an installed copy with a stable hash. Expected numbers are written
out here from docs/PAPER.md on purpose, not read back from constants.py.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from marxbot_mj.world import constants as C
from marxbot_mj.world import scanner
from marxbot_mj.world import scene as model_mod
from marxbot_mj.world import stations as station_geometry
from mjcf import generate_scanner

OBJ = mujoco.mjtObj
N_RAYS = 180
SCAN_NAMES = [f"scan_{i:03d}" for i in range(N_RAYS)]

# docs/PAPER.md, "Docking station": (x_min, x_max, y_min, y_max), polychrome colour
PAPER_STATION = {
    "station_arm_left": ((-0.17, 0.23, 0.10, 0.20), (0.839, 0.153, 0.157)),  # arm +y, red
    "station_arm_right": ((-0.17, 0.23, -0.20, -0.10), (0.173, 0.627, 0.173)),  # arm -y, green
    "station_back": ((-0.17, -0.07, -0.10, 0.10), (1.0, 0.895, 0.201)),  # back wall, yellow
}
MONO_COLOUR = (0.0, 0.5, 0.5)


@pytest.fixture(scope="module")
def models() -> dict[str, mujoco.MjModel]:
    return {station: model_mod.build_model(station) for station in ("mono", "poly")}


@pytest.fixture(scope="module")
def poly(models) -> mujoco.MjModel:
    return models["poly"]


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, obj, name)
    assert index >= 0, f"no {obj.name} named {name!r} in the compiled model"
    return index


# --- names -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("obj", "name"),
    [
        (OBJ.mjOBJ_BODY, C.ROBOT_BODY),
        (OBJ.mjOBJ_BODY, C.STATION_BODY),
        (OBJ.mjOBJ_JOINT, C.ROOT_JOINT),
        (OBJ.mjOBJ_JOINT, C.LEFT_WHEEL_JOINT),
        (OBJ.mjOBJ_JOINT, C.RIGHT_WHEEL_JOINT),
        (OBJ.mjOBJ_ACTUATOR, C.LEFT_MOTOR),
        (OBJ.mjOBJ_ACTUATOR, C.RIGHT_MOTOR),
        (OBJ.mjOBJ_GEOM, C.CHASSIS_GEOM),
        (OBJ.mjOBJ_GEOM, C.FLOOR_GEOM),
        *[(OBJ.mjOBJ_GEOM, name) for name in C.STATION_GEOMS],
        (OBJ.mjOBJ_MATERIAL, C.STATION_MONO_MATERIAL),
        (OBJ.mjOBJ_SITE, C.SCANNER_SITE),
        (OBJ.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR),
    ],
)
@pytest.mark.parametrize("station", ["mono", "poly"])
def test_named_element_exists(models, station, obj, name):
    _id(models[station], obj, name)


def test_scan_sites_and_rangefinders_exist(poly):
    assert C.SCAN_RAYS == N_RAYS and C.SCAN_SITE_PREFIX == "scan_"
    site_ids = [_id(poly, OBJ.mjOBJ_SITE, name) for name in SCAN_NAMES]
    sensor_ids = [_id(poly, OBJ.mjOBJ_SENSOR, name) for name in SCAN_NAMES]
    assert mujoco.mj_name2id(poly, OBJ.mjOBJ_SITE, "scan_180") == -1
    rangefinders = poly.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER
    assert rangefinders.sum() == N_RAYS
    for site, sensor in zip(site_ids, sensor_ids, strict=True):
        assert poly.sensor_type[sensor] == mujoco.mjtSensor.mjSENS_RANGEFINDER
        assert poly.sensor_objtype[sensor] == OBJ.mjOBJ_SITE
        assert poly.sensor_objid[sensor] == site  # sensor scan_i reads along site scan_i
        assert poly.sensor_cutoff[sensor] == pytest.approx(1.5)


def test_station_contact_sensor_pairs_robot_and_station(poly):
    sensor = _id(poly, OBJ.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)
    assert poly.sensor_type[sensor] == mujoco.mjtSensor.mjSENS_CONTACT
    bodies = {
        (int(poly.sensor_objtype[sensor]), int(poly.sensor_objid[sensor])),
        (int(poly.sensor_reftype[sensor]), int(poly.sensor_refid[sensor])),
    }
    assert bodies == {
        (int(OBJ.mjOBJ_BODY), _id(poly, OBJ.mjOBJ_BODY, C.ROBOT_BODY)),
        (int(OBJ.mjOBJ_BODY), _id(poly, OBJ.mjOBJ_BODY, C.STATION_BODY)),
    }


def test_build_model_without_rangefinders(poly):
    light = model_mod.build_model("poly", rangefinders=False)
    assert not np.any(light.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER)
    _id(light, OBJ.mjOBJ_SENSOR, C.STATION_CONTACT_SENSOR)
    assert light.nsite == poly.nsite  # the sites stay: the batched scan casts along them
    assert model_mod.model_hash(light) != model_mod.model_hash(poly)


# --- the generated scanner block -------------------------------------------------------------


def test_marxbot_xml_is_up_to_date_with_its_generator():
    text = (Path(model_mod.mjcf_dir()) / "marxbot.xml").read_text()
    assert generate_scanner.render(text) == text, "run `python mjcf/generate_scanner.py`"


def test_generator_rewrites_a_stale_block():
    # The check above is only worth something if render() really rewrites the blocks.
    text = (Path(model_mod.mjcf_dir()) / "marxbot.xml").read_text()
    stale = text.replace('zaxis="-1 0 0"', 'zaxis="0 1 0"', 1).replace(
        'cutoff="1.5"', 'cutoff="2.5"', 1
    )
    assert stale != text
    assert generate_scanner.render(stale) == text


# --- scanner geometry ------------------------------------------------------------------------


def test_scan_sites_follow_the_index_convention(poly):
    robot = _id(poly, OBJ.mjOBJ_BODY, C.ROBOT_BODY)
    mat = np.zeros(9)
    for i, name in enumerate(SCAN_NAMES):
        site = _id(poly, OBJ.mjOBJ_SITE, name)
        assert poly.site_bodyid[site] == robot
        np.testing.assert_allclose(poly.site_pos[site], [0.0, 0.0, 0.11], atol=1e-12)
        mujoco.mju_quat2Mat(mat, poly.site_quat[site])
        z_axis = mat.reshape(3, 3)[:, 2]
        angle = -math.pi + i * 2 * math.pi / N_RAYS
        np.testing.assert_allclose(z_axis, [math.cos(angle), math.sin(angle), 0.0], atol=1e-9)
    scanner_site = _id(poly, OBJ.mjOBJ_SITE, C.SCANNER_SITE)
    np.testing.assert_allclose(poly.site_pos[scanner_site], [0.0, 0.0, 0.11], atol=1e-12)


def test_landmark_rays(poly):
    """Index 0 backwards, 90 straight ahead (+x), 135 to the left (+y): counter-clockwise."""
    mat = np.zeros(9)
    expected = {0: (-1, 0, 0), 45: (0, -1, 0), 90: (1, 0, 0), 135: (0, 1, 0)}
    for i, axis in expected.items():
        mujoco.mju_quat2Mat(mat, poly.site_quat[_id(poly, OBJ.mjOBJ_SITE, SCAN_NAMES[i])])
        np.testing.assert_allclose(mat.reshape(3, 3)[:, 2], axis, atol=1e-12)


def test_world_scan_sites_match_scanner_ray_directions(poly_physics):
    """The MJCF sites (used by the rangefinders) and scanner.ray_directions agree at any yaw."""
    yaw = 0.7
    poly_physics.set_robot_pose(-1.0, 2.0, yaw)
    site_ids = [_id(poly_physics.model.ptr, OBJ.mjOBJ_SITE, n) for n in SCAN_NAMES]
    z_axes = poly_physics.data.site_xmat[site_ids].reshape(-1, 3, 3)[:, :, 2]
    np.testing.assert_allclose(z_axes, scanner.ray_directions(yaw), atol=1e-9)
    origins = poly_physics.data.site_xpos[site_ids]
    np.testing.assert_allclose(origins[:, :2], np.tile([-1.0, 2.0], (N_RAYS, 1)), atol=1e-9)
    np.testing.assert_allclose(origins[:, 2], 0.11, atol=1e-3)  # resting sinks it < 1 mm


# --- robot dimensions ------------------------------------------------------------------------


def test_reference_numbers_in_constants():
    assert C.ROBOT_RADIUS == 0.085
    assert C.AXLE == 0.15
    assert C.WHEEL_RADIUS == 0.027
    assert C.MAX_WHEEL_SPEED == 0.30
    assert C.SCANNER_HEIGHT == 0.11
    assert C.SCAN_RANGE == 1.5
    assert C.SCAN_MISS_COLOUR == (0.5, 0.5, 0.5)
    assert station_geometry.HEIGHT == 0.40
    assert C.FIXED_GOAL == pytest.approx((0.3898, 0.0, math.pi))
    assert C.RING_GOAL_RADII == (0.5422, 1.0844)
    for name, (box, _) in PAPER_STATION.items():
        assert tuple(station_geometry.BOXES[C.STATION_GEOMS.index(name)]) == box


def test_wheels(poly):
    left = _id(poly, OBJ.mjOBJ_GEOM, "left_wheel")
    right = _id(poly, OBJ.mjOBJ_GEOM, "right_wheel")
    for geom in (left, right):
        assert poly.geom_type[geom] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert poly.geom_size[geom][0] == pytest.approx(0.027)
    left_joint = _id(poly, OBJ.mjOBJ_JOINT, C.LEFT_WHEEL_JOINT)
    right_joint = _id(poly, OBJ.mjOBJ_JOINT, C.RIGHT_WHEEL_JOINT)
    robot = _id(poly, OBJ.mjOBJ_BODY, C.ROBOT_BODY)
    for joint, geom in ((left_joint, left), (right_joint, right)):
        assert poly.jnt_type[joint] == mujoco.mjtJoint.mjJNT_HINGE
        body = poly.jnt_bodyid[joint]
        assert poly.geom_bodyid[geom] == body and poly.body_parentid[body] == robot
        np.testing.assert_allclose(poly.jnt_axis[joint], [0, 1, 0])  # +rotation drives +x
    left_pos = poly.body_pos[poly.jnt_bodyid[left_joint]]
    right_pos = poly.body_pos[poly.jnt_bodyid[right_joint]]
    assert left_pos[1] > 0 > right_pos[1]  # left is +y
    assert left_pos[1] - right_pos[1] == pytest.approx(0.15)
    assert left_pos[0] == pytest.approx(0.0) and right_pos[0] == pytest.approx(0.0)
    assert left_pos[2] == pytest.approx(0.027) and right_pos[2] == pytest.approx(0.027)


def test_chassis(poly):
    chassis = _id(poly, OBJ.mjOBJ_GEOM, C.CHASSIS_GEOM)
    assert poly.geom_type[chassis] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert poly.geom_size[chassis][0] == pytest.approx(0.085)
    assert poly.geom_bodyid[chassis] == _id(poly, OBJ.mjOBJ_BODY, C.ROBOT_BODY)
    top = poly.geom_pos[chassis][2] + poly.geom_size[chassis][1]
    assert top > 0.11  # the scanner sits within the body, which it must not see


def test_root_joint_is_free(poly):
    joint = _id(poly, OBJ.mjOBJ_JOINT, C.ROOT_JOINT)
    assert poly.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE
    assert poly.jnt_bodyid[joint] == _id(poly, OBJ.mjOBJ_BODY, C.ROBOT_BODY)


@pytest.mark.parametrize(
    ("motor", "joint"), [(C.LEFT_MOTOR, C.LEFT_WHEEL_JOINT), (C.RIGHT_MOTOR, C.RIGHT_WHEEL_JOINT)]
)
def test_motors(poly, motor, joint):
    act = _id(poly, OBJ.mjOBJ_ACTUATOR, motor)
    assert poly.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT
    assert poly.actuator_trnid[act][0] == _id(poly, OBJ.mjOBJ_JOINT, joint)
    assert poly.actuator_ctrllimited[act]
    np.testing.assert_allclose(poly.actuator_ctrlrange[act], [-0.30, 0.30])
    assert poly.actuator_gear[act][0] == pytest.approx(0.027)  # ctrl is a rim speed in m/s


def test_actuator_order_is_left_then_right(poly):
    # physics.set_control(action) writes (left, right) into ctrl in actuator order.
    assert poly.nu == 2
    assert _id(poly, OBJ.mjOBJ_ACTUATOR, C.LEFT_MOTOR) == 0
    assert _id(poly, OBJ.mjOBJ_ACTUATOR, C.RIGHT_MOTOR) == 1


# --- the station -----------------------------------------------------------------------------


@pytest.mark.parametrize("station", ["mono", "poly"])
def test_station_geometry(models, station):
    model = models[station]
    body = _id(model, OBJ.mjOBJ_BODY, C.STATION_BODY)
    assert model.body_jntnum[body] == 0 and model.body_weldid[body] == 0  # static
    station_geoms = np.flatnonzero(model.geom_bodyid == body)
    assert sorted(model.geom(int(g)).name for g in station_geoms) == sorted(PAPER_STATION)
    for name, ((x0, x1, y0, y1), _) in PAPER_STATION.items():
        geom = _id(model, OBJ.mjOBJ_GEOM, name)
        assert model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX
        centre = model.body_pos[body] + model.geom_pos[geom]
        half = model.geom_size[geom]
        np.testing.assert_allclose(model.geom_quat[geom], [1, 0, 0, 0])
        np.testing.assert_allclose(centre - half, [x0, y0, 0.0], atol=1e-12)
        np.testing.assert_allclose(centre + half, [x1, y1, 0.40], atol=1e-12)


@pytest.mark.parametrize("station", ["mono", "poly"])
def test_station_colours(models, station):
    model = models[station]
    colours = scanner.geom_colours(model)
    for name, (_, poly_colour) in PAPER_STATION.items():
        geom = _id(model, OBJ.mjOBJ_GEOM, name)
        expected = MONO_COLOUR if station == "mono" else poly_colour
        rgba = model.mat_rgba[model.geom_matid[geom]] if model.geom_matid[geom] >= 0 else None
        np.testing.assert_allclose(rgba[:3], expected, atol=1e-6)  # the MJCF holds the paper's
        np.testing.assert_array_equal(colours[geom], np.round(np.array(expected) * 255))  # 8 bit
        assert model.geom_rgba[geom][3] == 1.0 or model.geom_matid[geom] >= 0
        if model.geom_matid[geom] >= 0:
            assert model.mat_rgba[model.geom_matid[geom]][3] == 1.0  # alpha 0 is unseen


def test_bounding_radius():
    corners = [
        (x, y) for (x0, x1, y0, y1), _ in PAPER_STATION.values() for x in (x0, x1) for y in (y0, y1)
    ]
    assert max(math.hypot(x, y) for x, y in corners) == pytest.approx(
        C.STATION_BOUNDING_RADIUS, abs=1e-4
    )


# --- loading ---------------------------------------------------------------------------------


def test_model_hash_is_stable_and_differs_between_stations(models):
    again = {station: model_mod.build_model(station) for station in ("mono", "poly")}
    for station in ("mono", "poly"):
        digest = model_mod.model_hash(models[station])
        assert len(digest) == 64 and int(digest, 16) >= 0
        assert digest == model_mod.model_hash(again[station])
    assert model_mod.model_hash(models["mono"]) != model_mod.model_hash(models["poly"])


@pytest.mark.parametrize("bad", ["rainbow", "Mono", "", None])
def test_unknown_station(bad):
    with pytest.raises(ValueError, match=r"station .*choose one of mono, poly"):
        model_mod.build_model(bad)


def test_resting_height_is_on_the_floor(poly):
    assert -2e-3 < model_mod.resting_height(poly) <= 0.0


_INSTALLED_SCRIPT = """
import sys
from pathlib import Path
site = Path(sys.argv[1]).resolve()
import marxbot_mj, marxbot_mj.world.scene as m
assert Path(marxbot_mj.__file__).resolve().is_relative_to(site), marxbot_mj.__file__
assert m.mjcf_dir().resolve().is_relative_to(site), m.mjcf_dir()
for station in ("mono", "poly"):
    print(station, m.model_hash(m.build_model(station)))
"""


def test_compiles_from_an_installed_copy(tmp_path, models):
    """Lay the packages out as a wheel install would (pyproject's package-data: *.py in
    every package, *.xml and README.md in mjcf, installed as marxbot_mj/mjcf) away from the
    source tree, and load from it."""
    source = Path(model_mod.__file__).resolve().parents[2]
    site = tmp_path / "site-packages"
    shutil.copytree(
        source / "marxbot_mj",
        site / "marxbot_mj",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    installed_mjcf = site / "marxbot_mj" / "mjcf"
    installed_mjcf.mkdir()
    for pattern in ("*.py", "*.xml", "README.md"):
        for path in (source / "mjcf").glob(pattern):
            shutil.copy2(path, installed_mjcf / path.name)
    env = {**os.environ, "PYTHONPATH": str(site)}
    result = subprocess.run(
        [sys.executable, "-c", _INSTALLED_SCRIPT, str(site)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    hashes = dict(line.split() for line in result.stdout.splitlines())
    for station in ("mono", "poly"):
        assert hashes[station] == model_mod.model_hash(models[station])
