"""Tests of the 360-degree colour scan (marxbot_mj.world.scanner and Physics.scan).

Expected readings are computed here by hand: 2-D ray/box intersections against the station
boxes as docs/PAPER.md gives them (the boxes are 0.40 m tall and the rays horizontal
at 0.11 m, so a ray hits a box exactly when its 2-D line does). The scan must also agree with
MuJoCo's own rangefinder sensors on every ray they report within range.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from marxbot_mj.world import constants as C
from marxbot_mj.world import scanner

N_RAYS = 180
RANGE = 1.5


def _8bit(rgb):
    """docs/PAPER.md's colours in [0, 1] as the scanner reports them, 8 bits a channel."""
    return np.round(np.asarray(rgb) * 255).astype(np.uint8)


GREY = _8bit([0.5, 0.5, 0.5])
MONO = _8bit([0.0, 0.5, 0.5])
# docs/PAPER.md: (x_min, x_max, y_min, y_max), polychrome colour
BOXES = (
    ((-0.17, 0.23, 0.10, 0.20), _8bit([0.839, 0.153, 0.157])),  # arm +y, red
    ((-0.17, 0.23, -0.20, -0.10), _8bit([0.173, 0.627, 0.173])),  # arm -y, green
    ((-0.17, -0.07, -0.10, 0.10), _8bit([1.0, 0.895, 0.201])),  # back wall, yellow
)
RED, GREEN, YELLOW = (colour for _, colour in BOXES)
ROBOT_COLOURS = [
    _8bit(c) for c in ((0.85, 0.85, 0.88), (0.15, 0.15, 0.15), (0.4, 0.4, 0.4), (0.9, 0.2, 0.2))
]
HYP = settings(max_examples=40, deadline=None, database=None)


def _ray_box(px, py, dx, dy, box):
    """Entry distance of the ray (p + t d, t >= 0) into the 2-D box, or inf."""
    x0, x1, y0, y1 = box
    t_near, t_far = -math.inf, math.inf
    for p, d, lo, hi in ((px, dx, x0, x1), (py, dy, y0, y1)):
        if abs(d) < 1e-15:
            if not lo <= p <= hi:
                return math.inf
            continue
        t1, t2 = (lo - p) / d, (hi - p) / d
        t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
    if t_near > t_far or t_near < 0:
        return math.inf
    return t_near


def _first_hit(px, py, angle):
    hits = [_ray_box(px, py, math.cos(angle), math.sin(angle), box) for box, _ in BOXES]
    index = int(np.argmin(hits))
    return hits[index], index


def expected_scan(x, y, yaw, station):
    """Hand-computed (distance, colour, robust) for the 180 rays; `robust` marks rays whose
    hit does not change when the ray turns by 1e-5 rad (not through a box corner)."""
    distance, colour = np.full(N_RAYS, RANGE), np.tile(GREY, (N_RAYS, 1))
    robust = np.ones(N_RAYS, dtype=bool)
    for i in range(N_RAYS):
        angle = yaw - math.pi + i * 2 * math.pi / N_RAYS
        hits = [_first_hit(x, y, angle + e) for e in (0.0, -1e-5, 1e-5)]
        (t, box), others = hits[0], hits[1:]
        for t_other, box_other in others:
            t_in, t_other_in = min(t, 10.0), min(t_other, 10.0)
            if box_other != box or abs(t_in - t_other_in) > 1e-4 or abs(t - RANGE) < 1e-4:
                robust[i] = False
        if t <= RANGE:
            distance[i] = t
            colour[i] = MONO if station == "mono" else BOXES[box][1]
    return distance, colour, robust


def _clear_of_station(x, y, margin=0.001):
    for (x0, x1, y0, y1), _ in BOXES:
        dx, dy = max(x0 - x, 0, x - x1), max(y0 - y, 0, y - y1)
        if math.hypot(dx, dy) < C.ROBOT_RADIUS + margin:
            return False
    return True


def _clear_position(rng, x_range, y_range):
    """A random (x, y) in the box where the robot clears the station."""
    while True:
        x, y = rng.uniform(*x_range), rng.uniform(*y_range)
        if _clear_of_station(x, y):
            return x, y


def _check_against_reference(physics, station, pose):
    physics.set_robot_pose(*pose)
    distance, colour = physics.scan()
    want_distance, want_colour, robust = expected_scan(*pose, station)
    assert robust.sum() > 150
    np.testing.assert_allclose(distance[robust], want_distance[robust], atol=2e-5)
    np.testing.assert_array_equal(colour[robust], want_colour[robust])
    return distance, colour


# --- poses near the station, computed by hand ------------------------------------------------


def test_facing_the_back_wall_from_the_goal_line(physics, station):
    distance, colour = _check_against_reference(physics, station, (0.6898, 0.0, math.pi))
    assert distance[90] == pytest.approx(0.7598, abs=1e-5)  # back wall's front face, x = -0.07
    np.testing.assert_array_equal(colour[90], YELLOW if station == "poly" else MONO)
    # rays 89 and 91 are 2 degrees off the wall's normal
    assert distance[89] == pytest.approx(0.7598 / math.cos(math.radians(2)), abs=1e-5)
    assert distance[91] == pytest.approx(distance[89], abs=1e-6)
    # behind the robot (+x) there is nothing
    assert distance[0] == RANGE
    np.testing.assert_array_equal(colour[0], GREY)


def test_facing_away_from_the_station(physics, station):
    distance, colour = _check_against_reference(physics, station, (0.6898, 0.0, 0.0))
    assert distance[0] == pytest.approx(0.7598, abs=1e-5)  # index 0 looks backwards
    np.testing.assert_array_equal(colour[0], YELLOW if station == "poly" else MONO)
    front = slice(45, 136)  # the forward half-plane: nothing there
    np.testing.assert_array_equal(distance[front], RANGE)
    np.testing.assert_array_equal(colour[front], np.tile(GREY, (91, 1)))


def test_beside_an_arm(physics, station):
    distance, colour = _check_against_reference(physics, station, (0.03, 0.45, 0.0))
    assert distance[45] == pytest.approx(0.25, abs=1e-5)  # ray 45 points right (-y): arm +y
    np.testing.assert_array_equal(colour[45], RED if station == "poly" else MONO)
    np.testing.assert_array_equal(distance[91:180], RANGE)  # nothing on the left (+y) side


def test_inside_the_cavity(physics, station):
    # facing the back wall, 1.5 cm clear of each arm
    distance, colour = _check_against_reference(physics, station, (0.08, 0.0, math.pi))
    assert distance[90] == pytest.approx(0.15, abs=1e-5)  # back wall at x = -0.07
    assert distance[45] == pytest.approx(0.10, abs=1e-5)  # ray 45 (robot's right) = world +y
    assert distance[135] == pytest.approx(0.10, abs=1e-5)  # robot's left = world -y
    assert distance[0] == RANGE  # out through the opening
    if station == "poly":
        np.testing.assert_array_equal(colour[[90, 45, 135]], [YELLOW, RED, GREEN])
    else:
        np.testing.assert_array_equal(colour[[90, 45, 135]], [MONO] * 3)


def test_far_away_everything_misses(physics, station):
    for pose in ((3.5, -3.5, 1.0), (-2.0, 0.0, 0.0), (0.0, 1.9, -2.0)):
        physics.set_robot_pose(*pose)
        distance, colour = physics.scan()
        np.testing.assert_array_equal(distance, np.full(N_RAYS, RANGE, dtype=np.float32))
        np.testing.assert_array_equal(colour, np.tile(GREY, (N_RAYS, 1)))


def test_hit_just_beyond_range_is_a_miss(physics, station):
    pose = (1.74, 0.15, math.pi)  # arm +y's front face 1.51 m straight ahead
    physics.set_robot_pose(*pose)
    # MuJoCo reports this partly-within-cutoff geom at its true distance: the scan must clip.
    geom_id, raw = np.zeros(N_RAYS, np.int32), np.zeros(N_RAYS)
    origin = physics.named.data.site_xpos[C.SCANNER_SITE].copy()
    robot = physics.model.name2id(C.ROBOT_BODY, "body")
    mujoco.mj_multiRay(
        physics.model.ptr,
        physics.data.ptr,
        origin,
        scanner.ray_directions(pose[2]).ravel(),
        None,
        True,
        robot,
        geom_id,
        raw,
        None,
        N_RAYS,
        RANGE,
    )
    assert raw[90] == pytest.approx(1.51, abs=1e-6), "this pose no longer tests the clip"
    distance, colour = _check_against_reference(physics, station, pose)
    assert distance[90] == RANGE
    np.testing.assert_array_equal(colour[90], GREY)
    assert np.all(distance <= RANGE)
    misses = colour[distance == RANGE]
    np.testing.assert_array_equal(misses, np.broadcast_to(GREY, misses.shape))


@HYP
@given(x=st.floats(-1.6, 1.8), y=st.floats(-1.6, 1.6), yaw=st.floats(-math.pi, math.pi))
def test_random_poses_match_hand_computed_scan(mono_physics, poly_physics, x, y, yaw):
    assume(_clear_of_station(x, y))
    for station, physics in (("mono", mono_physics), ("poly", poly_physics)):
        _check_against_reference(physics, station, (x, y, yaw))


# --- agreement with the MJCF rangefinders ----------------------------------------------------


def test_scan_agrees_with_rangefinder_sensors(physics, station):
    rng = np.random.default_rng(20240611)
    rangefinder = [physics.model.name2id(f"scan_{i:03d}", "sensor") for i in range(N_RAYS)]
    compared = 0
    for _ in range(200):
        x, y = _clear_position(rng, (-1.5, 1.8), (-1.6, 1.6))
        physics.set_robot_pose(x, y, rng.uniform(-math.pi, math.pi))
        physics.forward()
        sensed = physics.data.sensordata[physics.model.sensor_adr[rangefinder]].copy()
        distance, colour = physics.scan()
        in_range = (sensed > 0) & (sensed < RANGE)
        np.testing.assert_allclose(distance[in_range], sensed[in_range], atol=1e-5)
        # where the rangefinder saw nothing within range, the scan reports a miss
        np.testing.assert_array_equal(distance[~in_range], RANGE)
        misses = colour[~in_range]
        np.testing.assert_array_equal(misses, np.broadcast_to(GREY, misses.shape))
        compared += int(in_range.sum())
    assert compared > 1500  # the poses really do see the station


# --- the robot itself, dtypes and shapes -----------------------------------------------------


def test_robot_never_sees_itself(poly_physics):
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, y = _clear_position(rng, (-1.2, 1.2), (-1.2, 1.2))
        poly_physics.set_robot_pose(x, y, rng.uniform(-math.pi, math.pi))
        distance, colour = poly_physics.scan()
        # the scanner sits inside the chassis: a self-hit would read under 0.085 m
        assert distance.min() > C.ROBOT_RADIUS
        for robot_colour in ROBOT_COLOURS:
            assert not np.any(np.all(colour == robot_colour, axis=1))


def test_scan_dtypes_shapes_and_ranges(physics):
    for pose in ((0.6898, 0.0, math.pi), (1.0, 1.0, 2.0), (3.0, 3.0, 0.0)):
        physics.set_robot_pose(*pose)
        distance, colour = physics.scan()
        assert distance.dtype == np.float32 and distance.shape == (N_RAYS,)
        assert colour.dtype == np.uint8 and colour.shape == (N_RAYS, 3)
        assert np.all(np.isfinite(distance)) and np.all((distance > 0) & (distance <= RANGE))


def test_scan_returns_fresh_arrays(poly_physics):
    poly_physics.set_robot_pose(0.6898, 0.0, math.pi)
    first, first_colour = poly_physics.scan()
    kept, kept_colour = first.copy(), first_colour.copy()
    poly_physics.set_robot_pose(3.0, 3.0, 0.0)
    poly_physics.scan()
    np.testing.assert_array_equal(first, kept)
    np.testing.assert_array_equal(first_colour, kept_colour)


# --- the pure functions ----------------------------------------------------------------------


def test_ray_angles():
    np.testing.assert_allclose(scanner.RAY_ANGLES, -np.pi + np.arange(180) * (2 * np.pi / 180))
    assert scanner.RAY_ANGLES[90] == 0.0


@pytest.mark.parametrize("yaw", [0.0, 0.5, -2.0, math.pi])
def test_ray_directions(yaw):
    directions = scanner.ray_directions(yaw)
    assert directions.shape == (N_RAYS, 3)
    angles = yaw - math.pi + np.arange(N_RAYS) * 2 * math.pi / N_RAYS
    np.testing.assert_allclose(
        directions, np.stack([np.cos(angles), np.sin(angles), 0 * angles], axis=1), atol=1e-12
    )
    np.testing.assert_allclose(directions[90], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)


def test_ray_directions_batch():
    yaws = np.array([[0.0, 1.0], [2.0, -3.0]])
    directions = scanner.ray_directions(yaws)
    assert directions.shape == (2, 2, N_RAYS, 3)
    np.testing.assert_allclose(directions[1, 0], scanner.ray_directions(2.0), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, atol=1e-12)


def test_geom_colours(poly_physics, mono_physics):
    for physics, station in ((poly_physics, "poly"), (mono_physics, "mono")):
        model = physics.model.ptr
        colours = scanner.geom_colours(model)
        assert colours.shape == (model.ngeom + 1, 3) and colours.dtype == np.uint8
        np.testing.assert_array_equal(colours[-1], GREY)
        chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, C.CHASSIS_GEOM)
        np.testing.assert_array_equal(colours[chassis], _8bit(model.geom_rgba[chassis, :3]))
        for (_, colour), name in zip(BOXES, C.STATION_GEOMS, strict=True):
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
            np.testing.assert_array_equal(colours[geom], MONO if station == "mono" else colour)


def test_colour_to_float_inverts_the_8_bit_rounding():
    values = np.arange(256, dtype=np.uint8)
    floats = scanner.colour_to_float(values)
    assert floats.dtype == np.float32 and floats[0] == 0.0 and floats[-1] == 1.0
    np.testing.assert_array_equal(_8bit(floats), values)


def test_scan_from_hits_clips_to_range():
    colours = _8bit([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0.5]])
    distance = np.array([0.3, 1.55, 2.0, 1.4999, -1.0, 0.7])
    geom_id = np.array([0, 0, 1, 2, -1, -1], dtype=np.int32)
    given_distance, given_ids = distance.copy(), geom_id.copy()
    out_distance, out_colour = scanner.scan_from_hits(distance, geom_id, colours)
    assert out_distance.dtype == np.float32 and out_colour.dtype == np.uint8
    assert out_distance.shape == (6,) and out_colour.shape == (6, 3)
    np.testing.assert_allclose(out_distance, [0.3, 1.5, 1.5, 1.4999, 1.5, 1.5], atol=1e-7)
    np.testing.assert_array_equal(out_distance[[1, 2, 4, 5]], np.float32(1.5))
    red, blue = _8bit([1, 0, 0]), _8bit([0, 0, 1])
    np.testing.assert_array_equal(out_colour, [red, GREY, GREY, blue, GREY, GREY])
    np.testing.assert_array_equal(distance, given_distance)  # inputs untouched
    np.testing.assert_array_equal(geom_id, given_ids)


def test_scan_from_hits_batched():
    colours = _8bit([[1, 0, 0], [0.5, 0.5, 0.5]])
    distance = np.array([[0.4, 1.6], [-1.0, 1.2]])
    geom_id = np.array([[0, 0], [-1, 0]], dtype=np.int32)
    out_distance, out_colour = scanner.scan_from_hits(distance, geom_id, colours)
    assert out_distance.shape == (2, 2) and out_colour.shape == (2, 2, 3)
    np.testing.assert_allclose(out_distance, [[0.4, 1.5], [1.5, 1.2]], atol=1e-7)
    np.testing.assert_array_equal(out_colour[:, :, 0], [[255, 128], [128, 255]])


def test_rays_out_of_reach_miss(poly_physics):
    """Every ray `rays_in_reach` leaves out reads a miss when cast."""
    reach = scanner.reach_radius(poly_physics.model.ptr)
    assert reach == pytest.approx(C.STATION_BOUNDING_RADIUS, abs=1e-4)  # the arms' front corners
    rng = np.random.default_rng(8)
    kept = 0
    for _ in range(300):
        x, y = _clear_position(rng, (-2.2, 2.2), (-2.2, 2.2))
        pose = np.array([[x, y, rng.uniform(-math.pi, math.pi)]])
        poly_physics.set_robot_pose(*pose[0])
        distance, _ = poly_physics.scan()
        near = np.zeros(N_RAYS, dtype=bool)
        robot, ray = scanner.rays_in_reach(pose, reach)
        near[ray] = True
        assert np.all(robot == 0) and len(np.unique(ray)) == len(ray)
        assert np.all(distance[~near] == RANGE)
        kept += int(near.sum())
    assert kept < 0.3 * 300 * N_RAYS  # the test does leave most rays out


def test_directions_of_some_rays_are_those_of_all():
    yaw = np.array([0.3, -2.0, 3.1])
    robot, ray = np.array([0, 0, 2, 1, 2]), np.array([5, 179, 0, 90, 90])
    np.testing.assert_array_equal(
        scanner.ray_directions_of(yaw, robot, ray), scanner.ray_directions(yaw)[robot, ray]
    )


def test_colours_beyond_the_range_as_enki_saw_them(poly_physics):
    """2.5 m in front of the opening: out of range, so every ray reads 1.5 m; with an unlimited
    colour range the rays towards the station carry its colours, as Enki's scanner did."""
    poly_physics.set_robot_pose(2.5, 0.0, math.pi)
    distance, colour = poly_physics.scan()
    assert np.all(distance == C.SCAN_RANGE) and np.all(colour == 128)
    far_distance, far_colour = poly_physics.scan(colour_range=math.inf)
    assert np.all(far_distance == C.SCAN_RANGE)
    seen = np.any(far_colour != 128, axis=1)
    ahead = np.abs(scanner.RAY_ANGLES[seen]).max()  # index 90 points at the station
    assert 3 <= seen.sum() <= 20 and ahead < 0.2
    assert {tuple(c) for c in far_colour[seen]} <= {(214, 39, 40), (44, 160, 44), (255, 228, 51)}
    _, near = poly_physics.scan(colour_range=2.0)  # the station's front is 2.27 m away
    assert np.all(near == 128)
