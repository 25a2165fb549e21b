"""The seam between the runner and the simulations: what a backend must do for it.

A backend holds `capacity` independent simulations of the scene, one robot each, addressed by
row. The runner (`runner.py`) plays episodes on them through this interface alone, so another
backend (a GPU one, another simulator) can take their place; `mujoco_backend.py` is today's.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class SimulationBackend(Protocol):
    capacity: int  # simulations, rows 0 .. capacity - 1

    def reset(self, rows: np.ndarray, poses: np.ndarray) -> None:
        """Start the simulations `rows` afresh with their robots at rest at `poses` (K, 3)."""

    def step(self, rows: np.ndarray, commands: np.ndarray) -> None:
        """One control step (0.1 s) of the simulations `rows` under wheel speeds (K, 2)."""

    def poses(self, n: int) -> np.ndarray:
        """(n, 3) robot poses (x, y, yaw) of rows 0 .. n - 1."""

    def scan(
        self, rows: np.ndarray, poses: np.ndarray, colour_range: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scans of the robots of `rows`, whose poses are `poses` (K, 3): distance (K, 180)
        float32 in m, colour (K, 180, 3) uint8 of the surfaces within `colour_range` (m)."""

    def contacts(self, n: int) -> np.ndarray:
        """(n,) bool: the robots of rows 0 .. n - 1 touched the station in the last substep."""


# Backends by name, as "module:class", imported only when asked for: the Warp one needs the
# optional `gpu` extra (docs/WARP.md).
BACKENDS = {
    "mujoco": "marxbot_mj.runner.mujoco_backend:MujocoBatchBackend",
    "warp": "marxbot_mj.runner.warp_backend:WarpBackend",
}


def backend_class(name: str) -> type:
    """The backend class registered as `name` (`BACKENDS`)."""
    import importlib

    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}: choose from {sorted(BACKENDS)}")
    module, cls = BACKENDS[name].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as error:
        if name == "warp":
            raise ImportError(
                f"the warp backend needs mujoco-warp and warp-lang: pip install '.[gpu]' ({error})"
            ) from error
        raise
