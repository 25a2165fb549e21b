"""One vocabulary: the radii "near the goal" and the robot's constants have one definition each
(`world.constants`), and what restates them elsewhere is tied to it here."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.expert.near_goal import NearGoalConfig
from marxbot_mj.world import constants as C
from marxbot_mj.world import stations

ROOT = Path(__file__).resolve().parent.parent


def test_the_expert_reads_the_robot_s_constants():
    config = ExpertConfig()
    assert (config.v_max, config.max_wheel_speed) == (C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
    assert (config.axle, config.strip_half_width) == (C.AXLE, C.ROBOT_RADIUS)
    # Written 0.3898 in the expert (the datasets record it), the goal's x to the last bit.
    assert config.strip_x == (0.0, pytest.approx(C.FIXED_GOAL[0], abs=1e-15))


def test_the_near_goal_radii_nest():
    law = NearGoalConfig()
    assert C.NEAR_GOAL_START_RADIUS < C.NEAR_GOAL_WEIGHT_RADIUS < C.NEAR_GOAL_RELABEL_RADIUS
    assert law.radius_in < law.radius_out < C.NEAR_GOAL_RELABEL_RADIUS


def test_no_module_defines_a_near_goal_radius_of_its_own():
    found = []
    for top in ("marxbot_mj", "training", "marxbot_cli", "tools"):
        for path in (ROOT / top).rglob("*.py"):
            if path.name == "constants.py":
                continue
            for node in ast.parse(path.read_text()).body:
                targets = node.targets if isinstance(node, ast.Assign) else []
                for target in targets:
                    name = getattr(target, "id", "")
                    if "NEAR_GOAL" in name or "RELABEL" in name:
                        found.append(f"{path.relative_to(ROOT)}: {name}")
    assert found == []


def test_the_goal_is_set_from_the_station_s_shape():
    # The paper's 0.3048 m bounding radius is the reference station's farthest corner, read
    # from its MJCF (hypot(0.23, 0.20) = 0.30480 m); the Task 1 goal lies a robot radius past it.
    for name in stations.names():
        assert stations.get(name).bounding_radius == pytest.approx(
            C.STATION_BOUNDING_RADIUS, abs=1e-5
        )
    assert C.FIXED_GOAL[0] == C.STATION_BOUNDING_RADIUS + C.ROBOT_RADIUS
