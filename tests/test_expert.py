"""Tests of the omniscient expert (marxbot_mj.expert.law) on the exact unicycle
(marxbot_mj.expert.unicycle).

No MuJoCo. The whole file runs in a few seconds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from marxbot_mj.expert import law as expert_mod
from marxbot_mj.expert.law import (
    Expert,
    ExpertConfig,
    in_strip,
    polar_state,
    unicycle_command,
    wheel_speeds,
)
from marxbot_mj.expert.unicycle import (
    TASK1_GOAL,
    arc_step,
    goal_reached,
    sample_task1_initial_poses,
    simulate,
)
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import BOXES, station_distance

CFG = ExpertConfig()
HYP = settings(max_examples=150, deadline=None)

coord = st.floats(-3.0, 3.0, allow_nan=False)
yaw = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coord, coord, yaw)


def _grid(radii: np.ndarray, n_bearing: int, n_heading: int) -> np.ndarray:
    """(len(radii) * n_bearing * n_heading, 3) poses on a polar grid around the Task 1 goal."""
    r, b, h = np.meshgrid(
        radii,
        np.arange(n_bearing) * 2 * np.pi / n_bearing,
        np.arange(n_heading) * 2 * np.pi / n_heading,
        indexing="ij",
    )
    r, b, h = r.ravel(), b.ravel(), h.ravel()
    return np.stack([TASK1_GOAL[0] + r * np.cos(b), TASK1_GOAL[1] + r * np.sin(b), h], axis=-1)


def _switches(reverse: np.ndarray) -> np.ndarray:
    return (np.diff(reverse.astype(int), axis=-1) != 0).sum(axis=-1)


# --- convergence (closed loop on the unicycle) ---


def test_grid_converges_exactly():
    starts = _grid(np.array([0.02, 0.1, 0.4, 0.9, 1.4, 1.8]), 12, 8)
    res = simulate(starts, TASK1_GOAL, Expert(), steps=300)
    k = res["reached_step"]
    assert (k >= 0).all(), f"{(k < 0).sum()} grid starts never reach the goal: {starts[k < 0]}"
    # Only the corner ~1.3 m+ behind the station, facing away, needs more than 200 steps.
    corner = (starts[:, 0] < -0.9) & (np.cos(starts[:, 2]) < 0)
    assert (k[~corner] <= 200).all(), starts[~corner & (k > 200)]
    print(f"grid: {len(k)} starts, median {np.median(k)} steps, max {k.max()}")


def test_random_task1_starts_converge():
    starts = sample_task1_initial_poses(np.random.default_rng(1234), 1000)
    res = simulate(starts, TASK1_GOAL, Expert(), steps=200)
    k = res["reached_step"]
    frac = float((k >= 0).mean())
    print(
        f"1000 random Task 1 starts: {100 * frac:.2f} % reach the goal within 200 steps, "
        f"median {np.median(k[k >= 0])}"
    )
    assert frac >= 0.995
    # Once reached, the expert holds the goal: the final pose is still within tolerance.
    final = res["poses"][k >= 0, -1]
    assert goal_reached(final, np.broadcast_to(TASK1_GOAL, final.shape)).all()


def test_arbitrary_goals_converge_without_reverse_gear():
    rng = np.random.default_rng(7)
    n = 300
    rad = np.sqrt(rng.uniform(0.5422**2, 1.0844**2, n))
    bear = rng.uniform(0, 2 * np.pi, n)
    goals = np.stack([rad * np.cos(bear), rad * np.sin(bear), rng.uniform(-np.pi, np.pi, n)], -1)
    starts = goals + np.concatenate(
        [rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], axis=1
    )
    res = simulate(starts, goals, Expert(ExpertConfig(reverse_gear=False)), steps=300)
    assert (res["reached_step"] >= 0).all()
    assert not res["reverse"].any()


def test_wrong_theta_sign_diverges(monkeypatch):
    """The convergence tests can fail: the law with theta's sign flipped does not converge."""
    original = expert_mod.polar_state

    def flipped(robot, goal):
        r, theta, delta = original(robot, goal)
        return r, -theta, delta

    monkeypatch.setattr(expert_mod, "polar_state", flipped)
    starts = _grid(np.array([0.4, 0.9, 1.4]), 8, 4)
    res = simulate(starts, TASK1_GOAL, Expert(), steps=200)
    assert (res["reached_step"] >= 0).mean() < 0.5


def test_sign_conventions_by_simulation():
    """polar_state's signs obey r' = -v cos d, theta' = v sin d / r, delta' = w + v sin d / r."""
    rng = np.random.default_rng(3)
    n = 200
    robot = np.concatenate([rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1)
    goal = np.concatenate([rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1)
    v = rng.uniform(-0.3, 0.3, n)
    w = rng.uniform(-2, 2, n)
    r0, t0, d0 = polar_state(robot, goal)
    keep = (r0 > 0.1) & (np.abs(t0) < 3.0) & (np.abs(d0) < 3.0)
    dt = 1e-6
    wheels = np.stack([v - w * CFG.axle / 2, v + w * CFG.axle / 2], -1)
    r1, t1, d1 = polar_state(arc_step(robot, wheels, CFG.axle, dt), goal)
    np.testing.assert_allclose(((r1 - r0) / dt)[keep], (-v * np.cos(d0))[keep], atol=1e-4)
    np.testing.assert_allclose(((t1 - t0) / dt)[keep], (v * np.sin(d0) / r0)[keep], atol=1e-4)
    np.testing.assert_allclose(((d1 - d0) / dt)[keep], (w + v * np.sin(d0) / r0)[keep], atol=1e-4)


def test_reverse_gear_backs_out_of_the_strip():
    start = np.array([[0.2, 0.0, np.pi]])  # between the arms, facing the back wall
    res = simulate(start, TASK1_GOAL, Expert(), steps=200)
    assert res["reverse"][0, 0]
    assert res["v"][0, 0] < 0
    assert 0 <= res["reached_step"][0] <= 200
    # Without the strip trick the law turns round instead (it never drives backwards).
    res = simulate(start, TASK1_GOAL, Expert(ExpertConfig(reverse_gear=False)), steps=200)
    assert (res["v"][0] >= 0).all()


# --- hysteresis on the gear switch ---


@pytest.mark.parametrize("start", [(0.37, 0.09, 2.7), (0.39, 0.02, np.pi), (0.39, -0.05, 3.0)])
def test_hysteresis_removes_near_goal_chatter(start):
    p = np.array([start])
    assert np.hypot(*(p[0, :2] - TASK1_GOAL[:2])) <= 0.1
    paper = simulate(p, TASK1_GOAL, Expert(ExpertConfig(hysteresis=0.0)), steps=200)
    assert paper["reached_step"][0] == -1, "the paper's every-step re-check should chatter here"
    assert _switches(paper["reverse"])[0] >= 50
    ours = simulate(p, TASK1_GOAL, Expert(), steps=200)
    assert 0 <= ours["reached_step"][0] <= 100
    assert _switches(ours["reverse"])[0] <= 2


def test_gear_rule():
    cfg = ExpertConfig(hysteresis=0.05)
    hi = cfg.strip_x[1]
    path = np.array(
        [
            [0.2, 0.0, 0.0],
            [hi + 0.03, 0.0, 0.0],
            [hi + 0.06, 0.0, 0.0],
            [hi + 0.03, 0.0, 0.0],
            [hi - 0.01, 0.0, 0.0],
        ]
    )
    for h, expected in [
        (0.05, [True, True, False, False, True]),
        (0.0, [True, False, False, False, True]),
    ]:
        ex = Expert(dataclasses.replace(cfg, hysteresis=h))
        ex.reset(1)
        gears = []
        for p in path:
            ex(p[None], TASK1_GOAL)
            gears.append(bool(ex.reverse[0]))
        assert gears == expected, (h, gears)


def test_inactive_rows_keep_their_gear():
    ex = Expert()
    ex.reset(2)
    ex(np.array([[0.2, 0.0, 0.0], [0.2, 0.0, 0.0]]), TASK1_GOAL)
    assert ex.reverse.all()
    far = np.array([[1.5, 1.0, 0.0], [1.5, 1.0, 0.0]])
    ex(far, TASK1_GOAL, active=np.array([True, False]))
    assert ex.reverse.tolist() == [False, True]
    ex.reset(2)
    assert not ex.reverse.any()
    with pytest.raises(ValueError, match="reset for 2 runs"):
        ex(np.zeros((3, 3)), TASK1_GOAL)


def test_reverse_gear_flag_off_never_reverses():
    ex = Expert(ExpertConfig(reverse_gear=False))
    inside = np.array([[0.2, 0.0, 0.0], [0.3, 0.05, 1.0]])
    assert in_strip(inside, ex.config).all()
    ex(inside, TASK1_GOAL)
    assert not ex.reverse.any()


# --- properties of the law ---


@HYP
@given(robot=pose, goal=pose, rev=st.booleans())
def test_bounded_and_finite(robot, goal, rev):
    v, w = unicycle_command(np.array([robot]), np.array([goal]), CFG, np.array([rev]))
    raw, clamped = wheel_speeds(v, w, CFG)
    assert np.isfinite(v).all() and np.isfinite(w).all() and np.isfinite(raw).all()
    assert (np.abs(clamped) <= CFG.max_wheel_speed).all()
    assert abs(v[0]) <= CFG.v_max
    r, theta, delta = polar_state(np.array([robot]), np.array([goal]))
    # v = min(v_max / (1 + beta |kappa|^lam), k3 r): never faster than k3 r near the goal.
    assert abs(v[0]) <= CFG.k3 * r[0] + 1e-15
    assert -np.pi < theta[0] <= np.pi and -np.pi < delta[0] <= np.pi


@HYP
@given(robot=pose, goal=pose)
def test_law_matches_reference_equations(robot, goal):
    """v = min(v_max / (1 + beta |kappa|^lam), k3 r), omega = kappa v, with sin(delta)."""
    robot, goal = np.array([robot]), np.array([goal])
    r, th, de = (float(a[0]) for a in polar_state(robot, goal))
    assume(r > 1e-6)
    c = CFG
    kappa = (
        -(c.k2 * (de - math.atan(-c.k1 * th)) + (1 + c.k1 / (1 + (c.k1 * th) ** 2)) * math.sin(de))
        / r
    )
    v_exp = min(c.v_max / (1 + c.beta * abs(kappa) ** c.lam), c.k3 * r)
    v, w = unicycle_command(robot, goal, c, np.array([False]))
    assert v[0] == pytest.approx(v_exp, rel=1e-9, abs=1e-15)
    assert w[0] == pytest.approx(kappa * v_exp, rel=1e-9, abs=1e-12)
    # Reverse gear: the same law with both headings turned by pi, v negated, omega kept.
    turned = np.array([0.0, 0.0, np.pi])
    fv, fw = unicycle_command(robot + turned, goal + turned, c, np.array([False]))
    rv, rw = unicycle_command(robot, goal, c, np.array([True]))
    np.testing.assert_allclose([rv[0], rw[0]], [-fv[0], fw[0]], rtol=1e-9, atol=1e-12)


@HYP
@given(
    goal=pose,
    off=st.tuples(
        st.floats(-1e-3, 1e-3, allow_subnormal=True), st.floats(-1e-3, 1e-3, allow_subnormal=True)
    ),
    robot_yaw=yaw,
    rev=st.booleans(),
)
def test_no_nan_as_r_goes_to_zero(goal, off, robot_yaw, rev):
    robot = np.array([[goal[0] + off[0], goal[1] + off[1], robot_yaw]])
    g = np.array([goal])
    v, w = unicycle_command(robot, g, CFG, np.array([rev]))
    raw, clamped = wheel_speeds(v, w, CFG)
    assert np.isfinite(np.concatenate([v, w, raw.ravel(), clamped.ravel()])).all()
    r, _, _ = polar_state(robot, g)
    assert abs(v[0]) <= CFG.k3 * r[0] + 1e-15
    # omega stays bounded (k3 times the bracket) however close the robot is.
    assert abs(w[0]) <= CFG.k3 * (CFG.k2 * 2 * np.pi + 1 + CFG.k1)


def test_coincident_poses_and_theta_pi():
    g = np.array([[0.3898, 0.0, np.pi]])
    for robot in (g.copy(), g + [[0, 0, 1.0]], g + [[0, 0, np.pi]]):
        v, w = unicycle_command(robot, g, CFG, np.array([False]))
        assert v[0] == 0.0 and np.isfinite(w).all()
    # At the goal position the robot turns on the spot towards the goal heading.
    v, w = unicycle_command(g + [[0, 0, 0.5]], g, CFG, np.array([False]))
    assert v[0] == 0 and w[0] < 0
    # theta = +-pi exactly: goal heading along the line of sight, pointing back at the robot.
    for gy in (np.pi, -np.pi, 3 * np.pi):
        robot = np.array([[0.0, 0.0, 0.3]])
        goal = np.array([[1.0, 0.0, gy]])
        r, theta, _ = polar_state(robot, goal)
        assert theta[0] == pytest.approx(np.pi)
        for rev in (False, True):
            v, w = unicycle_command(robot, goal, CFG, np.array([rev]))
            assert np.isfinite(v).all() and np.isfinite(w).all()


def _mirror(p: np.ndarray) -> np.ndarray:
    return p * np.array([1.0, -1.0, -1.0])


@HYP
@given(robot=pose, goal=pose, rev=st.booleans())
def test_mirror_symmetry(robot, goal, rev):
    robot, goal = np.array([robot]), np.array([goal])
    flip = np.pi if rev else 0.0
    r, theta, delta = polar_state(robot + [0, 0, flip], goal + [0, 0, flip])
    # The law is discontinuous at theta, delta = +-pi (the wrap) and undefined at r = 0.
    assume(r[0] > 1e-6 and abs(abs(theta[0]) - np.pi) > 1e-6 and abs(abs(delta[0]) - np.pi) > 1e-6)
    v, w = unicycle_command(robot, goal, CFG, np.array([rev]))
    mv, mw = unicycle_command(_mirror(robot), _mirror(goal), CFG, np.array([rev]))
    np.testing.assert_allclose(mv, v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mw, -w, rtol=1e-9, atol=1e-12)
    _, wheels = wheel_speeds(v, w, CFG)
    _, mwheels = wheel_speeds(mv, mw, CFG)
    np.testing.assert_allclose(mwheels, wheels[:, ::-1], rtol=1e-9, atol=1e-12)


def test_mirror_symmetry_of_trajectories():
    starts = sample_task1_initial_poses(np.random.default_rng(5), 50)
    a = simulate(starts, TASK1_GOAL, Expert(), steps=200)
    b = simulate(_mirror(starts), _mirror(TASK1_GOAL[None])[0], Expert(), steps=200)
    np.testing.assert_array_equal(a["reached_step"], b["reached_step"])
    np.testing.assert_allclose(b["wheels"], a["wheels"][..., ::-1], atol=1e-7)


@HYP
@given(v=st.floats(-5, 5), w=st.floats(-50, 50))
def test_clamp_keeps_curvature(v, w):
    raw, clamped = wheel_speeds(np.array([v]), np.array([w]), CFG)
    assert (np.abs(clamped) <= CFG.max_wheel_speed).all()
    peak = np.abs(raw).max()
    if peak <= CFG.max_wheel_speed:
        np.testing.assert_array_equal(clamped, raw)
    else:
        # One common factor: clamped = s * raw with the larger wheel exactly at the limit.
        s = CFG.max_wheel_speed / peak
        np.testing.assert_allclose(clamped, s * raw, rtol=1e-12, atol=1e-15)
        assert np.abs(clamped).max() == pytest.approx(CFG.max_wheel_speed)


def test_wheel_speeds_use_half_the_axle():
    raw, _ = wheel_speeds(np.array([0.1]), np.array([0.4]), CFG)
    # omega = (right - left) / L: the commanded omega, not 2 omega (the original's bug).
    assert (raw[0, 1] - raw[0, 0]) / CFG.axle == pytest.approx(0.4)
    assert raw.mean() == pytest.approx(0.1)


# --- unicycle and start distribution ---


def test_arc_step_is_exact():
    p = np.array([[0.1, -0.2, 0.7], [0.0, 0.0, 0.0]])
    wheels = np.array([[0.1, 0.3], [0.2, 0.2]])
    # A full circle: omega = 0.2 / 0.15 rad/s, back to the start after 2 pi / omega seconds.
    period = 2 * np.pi / ((0.3 - 0.1) / CFG.axle)
    q = arc_step(p[:1], wheels[:1], CFG.axle, period)
    np.testing.assert_allclose(q, p[:1], atol=1e-12)
    half = arc_step(p[:1], wheels[:1], CFG.axle, period / 2)  # opposite side: 2 r away
    assert np.hypot(*(half[0, :2] - p[0, :2])) == pytest.approx(2 * 0.2 / (0.2 / CFG.axle))
    np.testing.assert_allclose(arc_step(p[1:], wheels[1:], CFG.axle, 2.0), [[0.4, 0.0, 0.0]])
    starts = sample_task1_initial_poses(np.random.default_rng(0), 20)
    a = simulate(starts, TASK1_GOAL, Expert(), steps=50, substeps=1)
    b = simulate(starts, TASK1_GOAL, Expert(), steps=50, substeps=8)
    np.testing.assert_allclose(a["poses"], b["poses"], atol=1e-9)


def test_simulate_outputs():
    starts = np.array([[1.0, 0.5, 0.0], TASK1_GOAL])
    res = simulate(starts, TASK1_GOAL, Expert(), steps=30)
    assert res["poses"].shape == (2, 31, 3)
    assert res["wheels"].shape == res["raw"].shape == (2, 30, 2)
    assert res["reverse"].shape == res["v"].shape == (2, 30)
    assert res["reached_step"].tolist() == [-1, 0]
    assert C.GOAL_POSITION_TOLERANCE == 1e-3
    assert C.GOAL_HEADING_TOLERANCE == pytest.approx(np.radians(0.5))


def test_task1_start_distribution():
    rng = np.random.default_rng(11)
    p = sample_task1_initial_poses(rng, 4000)
    assert p.shape == (4000, 3)
    d = np.hypot(p[:, 0] - TASK1_GOAL[0], p[:, 1] - TASK1_GOAL[1])
    assert d.max() <= 1.8 and (station_distance(p[:, :2]) >= 0.095).all()
    assert ((p[:, 2] >= 0) & (p[:, 2] < 2 * np.pi)).all()
    # Uniform over the disc: beyond 0.75 m (clear of the rejected station area)
    # P(d < 1.3 | d > 0.75) = (1.3^2 - 0.75^2) / (1.8^2 - 0.75^2) = 0.421.
    far = d > 0.75
    assert abs((d[far] < 1.3).mean() - 0.421) < 0.03
    bearing = np.arctan2(p[far, 1] - TASK1_GOAL[1], p[far, 0] - TASK1_GOAL[0])
    assert abs(np.cos(bearing).mean()) < 0.05 and abs(np.sin(bearing).mean()) < 0.05
    # Rejection happened: some draws near the goal fell on the station and were replaced.
    assert (d < 0.75).mean() < (0.75 / 1.8) ** 2
    np.testing.assert_array_equal(p, sample_task1_initial_poses(np.random.default_rng(11), 4000))


def test_station_distance():
    assert station_distance(np.array([[0.0, 0.15]]))[0] == 0.0
    assert station_distance(np.array([[0.33, 0.15]]))[0] == pytest.approx(0.1)
    assert station_distance(np.array([[0.0, 0.0]]))[0] == pytest.approx(0.07)


def test_wrap_angle():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.0, 2 * np.pi + 0.1, -0.1])
    upper = [np.pi, np.pi, np.pi, 0.0, 0.1, -0.1]  # (-pi, pi]: the expert's interval
    np.testing.assert_allclose(wrap_angle(a, include_pi=True), upper, atol=1e-12)
    lower = [-np.pi, -np.pi, -np.pi, 0.0, 0.1, -0.1]  # [-pi, pi): the task's
    np.testing.assert_allclose(wrap_angle(a), lower, atol=1e-12)


# --- configuration ---


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("k1", 0.0),
        ("k2", -1.0),
        ("k3", float("nan")),
        ("lam", 1.0),
        ("beta", 0.0),
        ("beta", float("inf")),
        ("v_max", -0.3),
        ("axle", 0.0),
        ("max_wheel_speed", 0.0),
        ("reverse_gear", 1),
        ("strip_x", (0.4, 0.0)),
        ("strip_x", (0.0,)),
        ("strip_x", "ab"),
        ("strip_half_width", 0.0),
        ("hysteresis", -0.01),
        ("k1", "1"),
        ("k2", True),
    ],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=rf"ExpertConfig\.{field}"):
        ExpertConfig(**{field: value})


def test_config_defaults():
    c = ExpertConfig()
    assert (c.k1, c.k2, c.k3, c.lam) == (1.0, 3.0, 2.0, 2.0)
    assert c.beta == pytest.approx(0.4 * 0.01**2)  # 0.4 in cm units
    assert (c.v_max, c.axle, c.max_wheel_speed) == (0.30, 0.15, 0.30)
    assert c.strip_x == (0.0, 0.3898) and c.strip_half_width == 0.085
    assert c.reverse_gear is True and c.hysteresis == 0.05
    assert ExpertConfig(strip_x=[0, 1]).strip_x == (0.0, 1.0)  # coerced, stays hashable
    hash(c)


def test_bad_pose_shapes():
    with pytest.raises(ValueError, match="robot_pose"):
        polar_state(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="goal_pose"):
        polar_state(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        polar_state(np.full((1, 3), math.nan), np.zeros(3))


def _inside_grown_box(points: np.ndarray, margin: float) -> np.ndarray:
    inside = np.zeros(points.shape[:-1], dtype=bool)
    for x0, x1, y0, y1 in BOXES:
        inside |= (
            (points[..., 0] >= x0 - margin)
            & (points[..., 0] <= x1 + margin)
            & (points[..., 1] >= y0 - margin)
            & (points[..., 1] <= y1 + margin)
        )
    return inside


@pytest.mark.parametrize("margin", [0.0, 0.05])
def test_segment_blocked_agrees_with_sampling_the_segment(margin):
    rng = np.random.default_rng(3)
    start, end = rng.uniform(-0.8, 0.8, (2000, 2)), rng.uniform(-0.8, 0.8, (2000, 2))
    end[::10, 0] = start[::10, 0]  # vertical and horizontal segments take the parallel branch
    end[5::10, 1] = start[5::10, 1]
    blocked = expert_mod.segment_blocked(start, end, margin)
    fractions = np.linspace(0.0, 1.0, 4001)[None, :, None]
    sampled = _inside_grown_box(start[:, None] + fractions * (end - start)[:, None], margin).any(1)
    assert np.all(blocked[sampled])  # a sampled point inside a box: the segment is blocked
    assert np.mean(blocked != sampled) < 0.005  # only corner grazes fall between the samples
    assert 0.2 < blocked.mean() < 0.8
