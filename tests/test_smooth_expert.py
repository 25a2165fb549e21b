"""The 'smooth' expert (marxbot_mj.expert.smooth, docking, search, planner) on the exact unicycle.

No MuJoCo except where a test says so. The file runs in well under a minute.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marxbot_mj.episode.rules import EXPERTS, EpisodeConfig, expert_config
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.law import Expert
from marxbot_mj.expert.near_goal import NearGoalConfig, goal_frame, near_goal_law
from marxbot_mj.expert.planner import BASE, GOAL, WAYPOINT, PlannerConfig, plan, rollout, waypoints
from marxbot_mj.expert.search import SearchConfig, arc_positions, arc_sees_within
from marxbot_mj.expert.smooth import (
    BACKOFF,
    FAR,
    NEAR,
    SEARCH,
    TURN,
    SmoothExpert,
    SmoothExpertConfig,
)
from marxbot_mj.expert.unicycle import TASK1_GOAL, arc_step, simulate
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import station_distance

NEAR_CFG = NearGoalConfig()
SMOOTH = expert_config("smooth", "fixed_goal")
HYP = settings(max_examples=200, deadline=None)


def _goal_poses(x, y, th) -> np.ndarray:
    """World poses of goal-frame offsets (x past the Task 1 goal, y left, heading error)."""
    x, y, th = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, th)))
    g = TASK1_GOAL
    c, s = math.cos(g[2]), math.sin(g[2])
    return np.column_stack(
        [g[0] + c * x - s * y, g[1] + s * x + c * y, wrap_angle(g[2] + th, include_pi=True)]
    )


def _near_starts(n: int, seed: int, half: float, degrees: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return _goal_poses(
        rng.uniform(-half, half, n),
        rng.uniform(-half, half, n),
        np.radians(rng.uniform(-1, 1, n) * degrees),
    )


# --- the near-goal law ---


def test_expert_builds_the_smooth_expert_and_keeps_the_others():
    assert type(Expert(SMOOTH)) is SmoothExpert
    assert type(Expert(expert_config("clearance", "fixed_goal"))) is Expert
    assert type(Expert(ExpertConfig())) is Expert
    assert "smooth" in EXPERTS and type(EpisodeConfig().expert_config) is SmoothExpertConfig


def test_paper_and_clearance_trajectories_are_unchanged():
    """Poses after 60 unicycle steps, recorded before the smooth expert was added."""
    starts = np.array(
        [[1.2, 0.8, 0.3], [-0.6, 0.1, 2.0], [0.5, -1.1, -1.0], [0.36, 0.02, 3.0], [-0.3, -0.5, 0.5]]
    )
    recorded = {
        "paper": [[0.494204355, 0.596176304, -0.787747825], [0.393053118, -4.198e-05, 3.115784776]],
        "clearance": [
            [0.548204789, 0.199235925, -1.495955058],
            [0.396453753, -0.000150031, 3.09650376],
        ],
    }
    for name, want in recorded.items():
        res = simulate(starts, TASK1_GOAL, Expert(expert_config(name, "fixed_goal")), steps=60)
        np.testing.assert_allclose(res["poses"][[1, 4], -1], want, atol=1e-6)
        np.testing.assert_allclose(
            res["poses"][0, -1], [0.616090027, 0.007665567, -3.072452554], atol=1e-6
        )


@HYP
@given(
    x=st.floats(-0.12, 0.12),
    y=st.floats(-0.12, 0.12),
    th=st.floats(-math.pi, math.pi),
    target=st.sampled_from([0.0, -0.03, -0.08]),
)
def test_near_law_is_bounded_and_finite(x, y, th, target):
    v, omega = near_goal_law(*(np.array([a]) for a in (x, y, th)), target, NEAR_CFG)
    limit = NEAR_CFG.v_max if target == 0 else NEAR_CFG.backoff_speed
    assert np.isfinite(v).all() and np.isfinite(omega).all()
    assert abs(v[0]) <= limit + 1e-12 and abs(omega[0]) <= NEAR_CFG.omega_max + 1e-12


def test_near_law_stops_inside_the_inner_tolerance_only():
    rng = np.random.default_rng(0)
    r = NEAR_CFG.stop_position * np.sqrt(rng.uniform(size=500))
    b = rng.uniform(-np.pi, np.pi, 500)
    th = rng.uniform(-1, 1, 500) * NEAR_CFG.stop_heading
    v, omega = near_goal_law(r * np.cos(b), r * np.sin(b), th, 0.0, NEAR_CFG)
    assert (v == 0).all() and (omega == 0).all()
    assert NEAR_CFG.stop_position < C.GOAL_POSITION_TOLERANCE
    assert NEAR_CFG.stop_heading < C.GOAL_HEADING_TOLERANCE
    # Just outside it the command is small but not zero, and points back in.
    v, omega = near_goal_law(np.array([0.002, -0.002]), np.zeros(2), np.zeros(2), 0.0, NEAR_CFG)
    assert v[0] < 0 < v[1] and np.abs(v).max() < 0.005 and (omega == 0).all()


def test_near_law_is_continuous_in_the_pose():
    """Off the stop zone's edge the command is Lipschitz: v by at most ~k_x per metre, omega by
    at most 2 rad/s per mm (the steepest: the lean towards the axis reversing with the direction
    of travel, 3 cm beside it)."""
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-0.03, 0.03, (2, 4000))
    th = np.radians(rng.uniform(-10, 10, 4000))
    keep = np.hypot(x, y) > 2 * NEAR_CFG.stop_position
    x, y, th = x[keep], y[keep], th[keep]
    d = 1e-4  # 0.1 mm and 0.1 mrad
    v0, w0 = near_goal_law(x, y, th, 0.0, NEAR_CFG)
    for dx, dy, dth in ((d, 0, 0), (0, d, 0), (0, 0, d)):
        v1, w1 = near_goal_law(x + dx, y + dy, th + dth, 0.0, NEAR_CFG)
        assert np.abs(v1 - v0).max() < 3 * NEAR_CFG.k_x * d
        assert np.abs(w1 - w0).max() < 0.2  # rad/s for a 0.1 mm nudge: no spin flip


def test_labels_near_the_goal_axis_are_small_and_do_not_flip():
    """Within 2 cm along the axis, |y| <= 1 mm, heading <= 3 deg: clearance spins at up to
    4 rad/s with signs set by mm offsets; the smooth expert stays below 1 rad/s, no flips."""
    g = np.meshgrid(
        np.linspace(-0.02, 0.02, 41),
        np.linspace(-1e-3, 1e-3, 9),
        np.radians(np.linspace(-3, 3, 7)),
        indexing="ij",
    )
    poses = _goal_poses(*(a.ravel() for a in g))
    omegas = {}
    for name in ("clearance", "smooth"):
        expert = Expert(expert_config(name, "fixed_goal"))
        expert.reset(len(poses))
        _, wheels = expert(poses, TASK1_GOAL)
        omegas[name] = ((wheels[:, 1] - wheels[:, 0]) / C.AXLE).reshape(g[0].shape)
    assert np.abs(omegas["clearance"]).max() > 3.5
    w = omegas["smooth"]
    assert np.abs(w).max() < 1.0
    for axis in range(3):
        a, b = np.moveaxis(w, axis, 0)[1:], np.moveaxis(w, axis, 0)[:-1]
        assert not ((np.sign(a) != np.sign(b)) & (np.abs(a) > 0.5) & (np.abs(b) > 0.5)).any()


def test_past_the_goal_backs_up_straight():
    poses = _goal_poses([0.005, 0.02, -0.01], 0.0, 0.0)
    expert = Expert(SMOOTH)
    expert.reset(3)
    _, wheels = expert(poses, TASK1_GOAL)
    v, omega = wheels.mean(axis=1), (wheels[:, 1] - wheels[:, 0]) / C.AXLE
    assert v[0] < 0 and v[1] < v[0] and v[2] > 0
    np.testing.assert_allclose(omega, 0.0, atol=1e-12)
    assert (expert.mode == NEAR).all() and not expert.reverse.any()


# --- closed loop on the unicycle ---


def test_near_goal_starts_stop_inside_the_tolerance_without_chatter():
    starts = _near_starts(400, 2, 0.02, 10)
    expert = Expert(SMOOTH)
    modes = []

    class Spy:
        config = SMOOTH

        def reset(self, n):
            expert.reset(n)

        def __call__(self, pose, goal):
            out = expert(pose, goal)
            modes.append(expert.mode)
            return out

        reverse = property(lambda self: expert.reverse)

    res = simulate(starts, TASK1_GOAL, Spy(), steps=120)
    assert (res["reached_step"] >= 0).all()
    x, y, th = goal_frame(res["poses"][:, -1], np.broadcast_to(TASK1_GOAL, (400, 3)))
    # All end inside the tolerance and almost all stopped dead inside the inner one; the rest
    # stalled within 1 mm, on the axis's side, where the command has decayed below 1 mm/s.
    stopped = (np.hypot(x, y) < NEAR_CFG.stop_position) & (np.abs(th) < NEAR_CFG.stop_heading)
    assert np.hypot(x, y).max() < C.GOAL_POSITION_TOLERANCE and stopped.mean() > 0.95
    assert (res["wheels"][stopped, -5:] == 0).all()  # stopped, no creep
    assert np.abs(res["wheels"][:, -1]).max() < 1e-3
    m = np.stack(modes, axis=1)
    switches = (np.diff(m.astype(int), axis=1) != 0).sum(axis=1)
    assert switches.max() <= 6  # NEAR <-> BACKOFF maneuvers, never a flip-flop
    signs = np.sign(np.where(np.abs(res["v"]) > 1e-3, res["v"], 0))
    nonzero = [s[s != 0] for s in signs]
    assert max(int((np.diff(s) != 0).sum()) for s in nonzero) <= 6


@pytest.mark.parametrize("offset", [0.0005, 0.001, 0.002])
def test_no_gear_chatter_on_mm_offsets(offset):
    """The paper's re-checked strip flips gear on mm offsets at the goal; here the mode settles."""
    starts = _goal_poses([offset, -offset, offset, 0.0], [0.0, offset, -offset, offset], 0.02)
    expert = Expert(SMOOTH)
    expert.reset(4)
    pose, seen = starts, []
    for _ in range(80):
        _, wheels = expert(pose, TASK1_GOAL)
        seen.append(expert.mode)
        pose = arc_step(pose, wheels, C.AXLE, C.CONTROL_TIMESTEP)
    m = np.stack(seen, axis=1)
    assert (m != FAR).all()
    assert ((np.diff(m.astype(int), axis=1) != 0).sum(axis=1) <= 2).all()


def test_task1_starts_converge_on_the_unicycle():
    initial, goals = draw_runs("fixed_goal", "uniform", 3, 300)
    res = simulate(initial, goals, Expert(SMOOTH), steps=200)
    assert (res["reached_step"] >= 0).mean() >= 0.995
    assert np.abs(res["wheels"][res["reached_step"] >= 0][:, -1]).max() < 1e-3  # no creep


def test_ring_goals_converge_and_keep_clear_on_the_unicycle():
    initial, goals = draw_runs("ring_goal", "uniform", 4, 60)
    res = simulate(initial, goals, Expert(expert_config("smooth", "ring_goal")), steps=200)
    assert (res["reached_step"] >= 0).mean() >= 0.98
    assert station_distance(res["poses"][..., :2]).min() > C.ROBOT_RADIUS


def test_the_replanning_expert_reaches_ring_goals_and_its_command_is_a_function_of_the_pose():
    """'replanning' plans afresh every step, so far from the goal (before the near-goal law's
    hysteresis takes over) a fresh expert put at any visited pose commands what it commanded
    there; the default expert's command also depends on the plan it made from its start."""
    initial, goals = draw_runs("ring_goal", "uniform", 4, 40)
    replanning = expert_config("replanning", "ring_goal")
    assert replanning.planner.replan_every == 1
    res = simulate(initial, goals, Expert(replanning), steps=200)
    assert (res["reached_step"] >= 0).mean() >= 0.95
    assert station_distance(res["poses"][..., :2]).min() > C.ROBOT_RADIUS
    steps = [10, 25, 40]
    at = res["poses"][:, steps].reshape(-1, 3)
    goal = np.repeat(goals, len(steps), axis=0)
    far = np.hypot(*goal_frame(at, goal)[:2]) > 0.3
    fresh = Expert(replanning)
    _, command = fresh(at, goal)
    np.testing.assert_allclose(command[far], res["wheels"][:, steps].reshape(-1, 2)[far])
    # The default expert keeps its plan between waypoints: some of its commands differ there.
    kept = simulate(initial, goals, Expert(expert_config("smooth", "ring_goal")), steps=200)
    at = kept["poses"][:, steps].reshape(-1, 3)
    far = np.hypot(*goal_frame(at, goal)[:2]) > 0.3
    _, command = Expert(expert_config("smooth", "ring_goal"))(at, goal)
    assert not np.allclose(command[far], kept["wheels"][:, steps].reshape(-1, 2)[far])


def test_the_aligning_expert_docks_and_barely_steers_at_a_lateral_offset():
    """'aligning' (a learner's control-head labels) docks ring goals to 2 cm / 5 deg on the
    unicycle, and 3 cm behind the goal, 1 cm off its axis, it turns a tenth as hard as the
    1 cm pursuit of 'replanning' (which leans 45 deg there)."""
    initial, goals = draw_runs("ring_goal", "uniform", 4, 40)
    aligning = expert_config("aligning", "ring_goal")
    assert aligning.planner.replan_every == 1 and aligning.near.stall_lateral > 1  # no back-off
    res = simulate(initial, goals, Expert(aligning), steps=200)
    x, y, th = goal_frame(res["poses"][:, -1], goals)
    docked = (np.hypot(x, y) < C.DOCKING_POSITION_TOLERANCE) & (
        np.abs(th) < C.DOCKING_HEADING_TOLERANCE
    )
    assert docked.mean() >= 0.95
    assert station_distance(res["poses"][..., :2]).min() > C.ROBOT_RADIUS
    turn = {
        name: near_goal_law(
            *np.array([[-0.03], [0.01], [0.0]]), 0.0, expert_config(name, "ring_goal").near
        )[1]
        for name in ("aligning", "replanning")
    }
    assert abs(turn["replanning"][0]) > 1.0 and abs(turn["aligning"][0]) < 0.1 * abs(
        turn["replanning"][0]
    )


# --- the search ---


def test_arc_positions_follow_the_unicycle():
    rng = np.random.default_rng(5)
    pose = np.column_stack([rng.uniform(-2, 2, (10, 2)), rng.uniform(-np.pi, np.pi, 10)])
    c = SearchConfig()
    wheels = np.tile([c.v - c.omega * C.AXLE / 2, c.v + c.omega * C.AXLE / 2], (10, 1))
    xy = arc_positions(pose, c.v, c.omega, C.CONTROL_TIMESTEP * np.arange(1, 31))
    p = pose
    for t in range(30):
        p = arc_step(p, wheels, C.AXLE, C.CONTROL_TIMESTEP)
        np.testing.assert_allclose(xy[:, t], p[:, :2], atol=1e-9)


def test_blank_scan_searches_or_turns_and_seen_scan_docks():
    c = SMOOTH.search
    assert abs(c.v + c.omega * C.AXLE / 2 - C.MAX_WHEEL_SPEED) < 1e-12  # outer wheel at the limit
    # 1.7 m from the station, facing along +y: the left arc curves towards it, or away.
    poses = np.array([[1.93, 0.0, math.pi / 2], [1.93, 0.0, -math.pi / 2], [1.93, 0.0, math.pi]])
    sees = arc_sees_within(poses, c)
    assert sees[0] and not sees[1]
    expert = Expert(SMOOTH)
    expert.reset(3)
    _, wheels = expert(poses, TASK1_GOAL, sees_station=np.array([False, False, True]))
    assert expert.mode.tolist() == [SEARCH, TURN, FAR]
    half = C.AXLE / 2
    np.testing.assert_allclose(wheels[0], [c.v - c.omega * half, c.v + c.omega * half])
    np.testing.assert_allclose(wheels[1], [-c.turn * half, c.turn * half])
    expert.reset(3)
    _, unseen = expert(poses, TASK1_GOAL)  # no sees_station: no search
    assert (expert.mode == FAR).all() and not np.allclose(unseen[0], wheels[0])
    with pytest.raises(ValueError, match="sees_station"):
        expert(poses, TASK1_GOAL, sees_station=np.array([True, False]))


def test_search_brings_every_blank_task1_start_into_sight_on_the_unicycle():
    initial, goals = draw_runs("fixed_goal", "uniform", 6, 2000)
    blank = station_distance(initial[:, :2]) > C.SCAN_RANGE
    starts = initial[blank][:100]
    expert = Expert(SMOOTH)
    expert.reset(len(starts))
    pose, sight = starts, np.full(len(starts), -1)
    for t in range(120):
        sees = station_distance(pose[:, :2]) < C.SCAN_RANGE
        sight[(sight < 0) & sees] = t
        _, wheels = expert(pose, goals[: len(starts)], sees_station=sees)
        assert np.isin(expert.mode[~sees], [SEARCH, TURN]).all()
        pose = arc_step(pose, wheels, C.AXLE, C.CONTROL_TIMESTEP)
    assert 0.1 < blank.mean() < 0.25 and (sight >= 0).all() and sight.max() <= 60


# --- the planner ---


def test_rollout_refuses_a_path_through_the_station_and_reverses_where_shorter():
    law = ExpertConfig(reverse_gear=False)
    start = np.array([[-0.6, 0.0, 0.0], [1.0, 0.0, math.pi], [1.0, 0.0, math.pi]])
    target = np.array([[1.0, 0.0, 0.0], [1.5, 0.0, math.pi], [1.5, 0.0, math.pi]])
    reverse = np.array([False, False, True])
    steps = rollout(start, target, reverse, np.full(3, 0.05), law, PlannerConfig())
    assert steps[0] == -1  # straight through the back wall
    assert 0 < steps[2] < 30 < steps[1]  # backing 0.5 m beats turning round


def test_waypoints_are_clear_of_the_inflated_station():
    w = waypoints(PlannerConfig())
    assert len(w) == 48
    assert station_distance(w[:, :2]).min() > C.ROBOT_RADIUS + PlannerConfig().margin + 0.05


def test_planned_legs_keep_clear_of_the_inflated_boxes():
    """Follow each run's plan on the unicycle, leg by leg, and check every pose."""
    cfg = expert_config("smooth", "ring_goal")
    initial, goals = draw_runs("ring_goal", "uniform", 8, 40)
    law, pc = cfg.park_kuipers(), cfg.planner
    kind, target, reverse, cost = plan(initial, goals, law, pc)
    assert np.isfinite(cost).all() and np.isin(kind, [GOAL, WAYPOINT]).all()
    assert (kind == WAYPOINT).any() and reverse.any()
    res = simulate(initial, goals, Expert(cfg), steps=200)
    need = np.minimum(C.ROBOT_RADIUS + pc.margin, station_distance(initial[:, :2]) - 0.002)
    dist = station_distance(res["poses"][..., :2]).min(axis=1)
    assert (dist >= need - 0.01).all(), dist[dist < need - 0.01]


def test_task1_planner_keeps_the_clearance_law_where_it_is_clear():
    cfg = SMOOTH
    initial, goals = draw_runs("fixed_goal", "uniform", 9, 50)
    kind, _, _, _ = plan(initial, goals, cfg.park_kuipers(), cfg.planner, cfg.base())
    assert (kind == BASE).mean() > 0.9
    # Beside an arm, facing it: the clearance law would touch it; the plan backs away.
    start = np.array([[0.219, 0.3, -0.547]])
    kind, _, reverse, cost = plan(
        start, TASK1_GOAL[None], cfg.park_kuipers(), cfg.planner, cfg.base()
    )
    assert kind[0] != BASE and reverse[0] and np.isfinite(cost[0])


def test_configs_reject_bad_values():
    with pytest.raises(ValueError, match="radius_in"):
        NearGoalConfig(radius_in=-1.0)
    with pytest.raises(ValueError):
        NearGoalConfig(radius_in=0.2)  # above radius_out
    with pytest.raises(ValueError, match="horizon"):
        SearchConfig(horizon=0)
    with pytest.raises(ValueError, match="margin"):
        PlannerConfig(margin=0.0)
    with pytest.raises(ValueError, match="replan_every"):
        PlannerConfig(replan_every=-1)
    with pytest.raises(ValueError, match="near"):
        SmoothExpertConfig(near="yes")
    with pytest.raises(ValueError, match="k1"):
        SmoothExpertConfig(k1=-1.0)
    assert dataclasses.replace(SMOOTH, search=None).search is None


def test_backoff_after_a_stall_beside_the_goal():
    expert = Expert(SMOOTH)
    expert.reset(1)
    pose = _goal_poses(0.0, 0.003, 0.0)  # beside the goal, aligned: no way in without backing
    _, wheels = expert(pose, TASK1_GOAL)
    assert expert.mode[0] == BACKOFF and wheels.mean() < 0


def test_cavity_starts_turn_on_the_spot_then_back_out_straight():
    """Deep in the cavity (1.5 cm from each arm), 40 deg off: turning a disc on the spot is
    always clear, backing out misaligned is not. The robot never closes in on an arm."""
    starts = np.array([[0.12, 0.01, math.pi + 0.7], [0.2, -0.012, math.pi - 0.7], [0.05, 0.0, 2.6]])
    res = simulate(starts, TASK1_GOAL, Expert(SMOOTH), steps=200)
    assert (res["reached_step"] >= 0).all()
    start = station_distance(starts[:, :2])
    closest = station_distance(res["poses"][..., :2]).min(axis=1)
    assert (closest > start - 0.002).all(), (start, closest)
    v = res["v"][:, :3]
    assert np.abs(v).max() < 0.01  # the first steps turn, they do not drive


def test_search_docks_where_no_turn_could_bring_the_station_into_sight():
    far = np.array([[3.2, 0.0, 0.0], [0.0, -3.0, 1.0]])  # > 1.5 m + the arc's reach away
    expert = Expert(SMOOTH)
    expert.reset(2)
    expert(far, TASK1_GOAL, sees_station=np.zeros(2, bool))
    assert (expert.mode == FAR).all()


@pytest.mark.parametrize("expert", [Expert(ExpertConfig()), SmoothExpert(SmoothExpertConfig())])
def test_per_run_state_before_reset_is_refused(expert):
    reads = [lambda: expert.reverse, lambda: expert.reset_slots(np.array([0]))]
    if isinstance(expert, SmoothExpert):
        reads.append(lambda: expert.mode)
    for read in reads:
        with pytest.raises(RuntimeError, match=r"reset\(n_runs\) has not been called"):
            read()
    expert.reset(3)
    assert expert.reverse.shape == (3,) and not expert.reverse.any()
