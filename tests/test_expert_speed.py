"""The planner's fast roll-outs (issue 33, item 2) give exactly what the scalar roll-outs gave.

`tests/data/expert_speed_reference.npz` holds the planner's results and the planning experts'
commands on a few hundred random states, recorded with the roll-outs as they were before they
were vectorised across runs and pruned (commit 60a2569, one roll-out step of all candidates at a
time, through `law.unicycle_command` and `unicycle.arc_step`): every value here must stay
bit-identical, as the datasets must (`tests/test_dataset_hashes.py`, whose pinned datasets use
the 'clearance' and 'paper' experts only, which never plan). Record again only on a commit whose
results are known to be right: `python tests/test_expert_speed.py --record`.

No MuJoCo; the file runs in a few seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.expert.law import Expert
from marxbot_mj.expert.planner import onward_costs, plan, rollout, waypoint_costs, waypoints
from marxbot_mj.expert.registry import get as expert
from marxbot_mj.expert.smooth import SmoothExpert
from marxbot_mj.expert.unicycle import TASK1_GOAL, simulate
from marxbot_mj.world import constants as C
from marxbot_mj.world.stations import station_distance

REFERENCE = Path(__file__).parent / "data" / "expert_speed_reference.npz"
PLAN = ("kind", "target", "reverse", "cost")  # what `plan` returns
COMMANDS = ("ring_replanning", "ring_smooth", "t1_smooth")  # first commands from the states
LOOPS = ("sim_replanning", "sim_smooth", "sim_t1_smooth")  # closed loops on the unicycle
RING = expert("replanning").config(docking=False)  # Task 2: the planner in either gear
SMOOTH_RING = expert("smooth").config(docking=False)
TASK1 = expert("smooth").config(docking=True)  # Task 1: the base law where it is clear


def _robots(rng: np.random.Generator, n: int, half: float = 1.4) -> np.ndarray:
    """(n, 3) poses uniform over a square round the station, none overlapping it."""
    out = np.empty((0, 3))
    while len(out) < n:
        p = np.column_stack(
            [rng.uniform(-half, half, (2 * n, 2)), rng.uniform(-np.pi, np.pi, 2 * n)]
        )
        out = np.concatenate([out, p[station_distance(p[:, :2]) >= C.ROBOT_RADIUS]])
    return out[:n]


def _near_waypoints(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) poses within 25 cm of a waypoint (some within reach of it)."""
    w = waypoints(RING.planner)[rng.integers(0, 48, n)]
    p = w + np.column_stack([rng.uniform(-0.25, 0.25, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    return p[station_distance(p[:, :2]) >= C.ROBOT_RADIUS]


def _near_station(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) poses within 2 cm of touching the station (from some, nothing is clear)."""
    out = np.empty((0, 3))
    while len(out) < n:
        p = np.column_stack(
            [rng.uniform(-0.5, 0.6, (20 * n, 2)), rng.uniform(-np.pi, np.pi, 20 * n)]
        )
        gap = station_distance(p[:, :2]) - C.ROBOT_RADIUS
        out = np.concatenate([out, p[(gap >= 0) & (gap < 0.02)]])
    return out[:n]


def _inputs() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(33)
    ring_robot = np.concatenate(
        [_robots(rng, 200), _near_waypoints(rng, 70), _near_station(rng, 60)]
    )
    ring_goal = draw_runs("ring_goal", "uniform", 11, len(ring_robot))[1]
    t1_robot = np.concatenate(
        [_robots(rng, 120, 1.0), draw_runs("fixed_goal", "uniform", 3, 60)[0]]
    )
    legs = 250
    leg_start = _robots(rng, legs)
    leg_target = np.where(
        rng.uniform(size=(legs, 1)) < 0.5,
        waypoints(RING.planner)[rng.integers(0, 48, legs)],
        draw_runs("ring_goal", "uniform", 12, legs)[1],
    )
    sim_start, sim_goal = draw_runs("ring_goal", "uniform", 13, 24)
    t1_start = draw_runs("fixed_goal", "uniform", 14, 24)[0]
    return {
        "ring_robot": ring_robot,
        "ring_goal": ring_goal,
        "t1_robot": t1_robot,
        "leg_start": leg_start,
        "leg_target": leg_target,
        "leg_reverse": rng.uniform(size=legs) < 0.5,
        "leg_stop": np.where(rng.uniform(size=legs) < 0.5, 0.05, 0.15),
        "sim_start": sim_start,
        "sim_goal": sim_goal,
        "t1_start": t1_start,
    }


def _outputs(x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Everything compared: the planner's pieces and the experts' commands."""
    law, pc = RING.park_kuipers(), RING.planner
    out: dict[str, np.ndarray] = {}
    out["rollout_steps"] = rollout(
        x["leg_start"], x["leg_target"], x["leg_reverse"], x["leg_stop"], law, pc
    )
    out["waypoint_costs"] = waypoint_costs(law, pc)
    out["onward"] = onward_costs(x["ring_goal"][:25], law, pc)
    ring_plan = plan(x["ring_robot"], x["ring_goal"], law, pc)
    for name, value in zip(PLAN, ring_plan, strict=True):
        out[f"ring_plan_{name}"] = value
    t1_goal = np.broadcast_to(TASK1_GOAL, x["t1_robot"].shape)
    t1_plan = plan(x["t1_robot"], t1_goal, TASK1.park_kuipers(), TASK1.planner, TASK1.base())
    for name, value in zip(PLAN, t1_plan, strict=True):
        out[f"t1_plan_{name}"] = value
    # The experts' first commands from these states (a fresh plan each), and closed loops on the
    # unicycle (plans again from the poses it reaches: every step for 'replanning').
    for name, cfg, robot, goal in (
        ("ring_replanning", RING, x["ring_robot"], x["ring_goal"]),
        ("ring_smooth", SMOOTH_RING, x["ring_robot"], x["ring_goal"]),
        ("t1_smooth", TASK1, x["t1_robot"], t1_goal),
    ):
        agent = SmoothExpert(cfg)
        agent.reset(len(robot))
        sees = station_distance(robot[:, :2]) < C.SCAN_RANGE
        out[f"{name}_raw"], out[f"{name}_clamped"] = agent(robot, goal, sees_station=sees)
    for name, cfg, start, goal, steps in (
        ("sim_replanning", RING, x["sim_start"], x["sim_goal"], 30),
        ("sim_smooth", SMOOTH_RING, x["sim_start"], x["sim_goal"], 100),
        ("sim_t1_smooth", TASK1, x["t1_start"], TASK1_GOAL, 100),
    ):
        out[f"{name}_raw"] = simulate(start, goal, Expert(cfg), steps=steps)["raw"]
    return out


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return dict(data)


@pytest.fixture(scope="module")
def outputs() -> dict[str, np.ndarray]:
    return _outputs(_inputs())


def test_the_inputs_are_the_recorded_ones(reference):
    for key, value in _inputs().items():
        assert np.array_equal(reference[f"in_{key}"], value), key


KEYS = [
    "rollout_steps",
    "waypoint_costs",
    "onward",
    *(f"{task}_plan_{name}" for task in ("ring", "t1") for name in PLAN),
    *(f"{name}_{kind}" for name in COMMANDS for kind in ("raw", "clamped")),
    *(f"{name}_raw" for name in LOOPS),
]


@pytest.mark.parametrize("key", KEYS)
def test_bit_identical_to_the_scalar_rollouts(key, outputs, reference):
    got, want = outputs[key], reference[key]
    assert got.shape == want.shape and got.dtype == want.dtype, key
    differ = got != want
    if want.dtype.kind == "f":  # bit for bit: the sign of a zero too
        differ |= np.signbit(got) != np.signbit(want)
    assert not differ.any(), f"{key}: {np.count_nonzero(differ)} of {differ.size} values differ"
    assert got.tobytes() == want.tobytes(), key


def test_the_reference_exercises_every_kind_of_plan(reference):
    """The states reach every branch: goal and waypoint legs in both gears, a waypoint within
    reach, no clear plan (Task 2), and the base law (Task 1)."""
    kind, reverse = reference["ring_plan_kind"], reference["ring_plan_reverse"]
    for k in (0, 2):  # GOAL, WAYPOINT
        assert (
            (kind == k).any() and (reverse & (kind == k)).any() and (~reverse & (kind == k)).any()
        )
    assert (~np.isfinite(reference["ring_plan_cost"])).any()
    assert (reference["t1_plan_kind"] == 1).any() and (reference["t1_plan_kind"] != 1).any()
    assert (reference["rollout_steps"] == -1).any() and (reference["rollout_steps"] > 0).any()


def record() -> None:
    x = _inputs()
    data = {**{f"in_{k}": v for k, v in x.items()}, **_outputs(x)}
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **data)
    print(f"recorded {len(data)} arrays in {REFERENCE} ({REFERENCE.stat().st_size:,} bytes)")


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_expert_speed.py --record")
    record()
