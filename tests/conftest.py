"""Small shared fixtures: one compiled Physics per station for the whole session.

Tests that use them set the robot pose (and control) themselves first, so sharing is safe.
"""

from __future__ import annotations

import pytest

from marxbot_mj.world.physics import Physics


@pytest.fixture(scope="session")
def poly_physics() -> Physics:
    return Physics.load("poly")


@pytest.fixture(scope="session")
def mono_physics() -> Physics:
    return Physics.load("mono")


@pytest.fixture(params=["mono", "poly"])
def station(request) -> str:
    """Each station colouring in turn."""
    return request.param


@pytest.fixture
def physics(station, mono_physics, poly_physics) -> Physics:
    """The session's Physics for `station` (request both to know which one you got)."""
    return {"mono": mono_physics, "poly": poly_physics}[station]
