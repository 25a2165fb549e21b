"""The seam between the runner and the simulations: what a backend must do for it, and which one
a command uses (`Simulator`: `--backend mujoco|warp`, `--backend-device`).

A backend holds `capacity` independent simulations of the scene, one robot each, addressed by
row. The runner (`batch.py`) plays episodes on them through this interface alone, so another
backend (a GPU one, another simulator) can take their place: `mujoco_backend.py` (MuJoCo's
`mujoco.batch` on the CPU threads, the default) and `warp_backend.py` (MuJoCo Warp, on a GPU or
Warp's CPU device; the optional `gpu` extra, docs/WARP.md).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from marxbot_mj.fields import validate

if TYPE_CHECKING:
    import mujoco


class SimulationBackend(Protocol):
    capacity: int  # simulations, rows 0 .. capacity - 1

    @classmethod
    def lanes(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None,
    ) -> list[SimulationBackend]:
        """The backends a runner of `capacity` slots plays on, each driven by its own thread
        (their capacities add up to `capacity`)."""

    @classmethod
    def single(
        cls,
        model: mujoco.MjModel,
        static_model: mujoco.MjModel,
        capacity: int,
        threads: int,
        device: str | None,
    ) -> SimulationBackend:
        """All `capacity` simulations in one backend on all `threads` (a benchmark's bare
        stepping)."""

    def describe(self) -> dict[str, Any]:
        """What a dataset records of the simulations it came from: at least the device."""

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
# optional `gpu` extra (docs/WARP.md). `packages`: the distributions a dataset records.
BACKENDS = {
    "mujoco": "marxbot_mj.runner.mujoco_backend:MujocoBatchBackend",
    "warp": "marxbot_mj.runner.warp_backend:WarpBackend",
}
PACKAGES = {"mujoco": (), "warp": ("mujoco-warp", "warp-lang")}
DEFAULT_BACKEND = "mujoco"


def _module(package: str) -> str:
    """The module a distribution installs ('mujoco-warp' -> 'mujoco_warp', 'warp-lang' ->
    'warp')."""
    return {"warp-lang": "warp"}.get(package, package.replace("-", "_"))


def backend_class(name: str) -> type:
    """The backend class registered as `name` (`BACKENDS`)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}: choose from {sorted(BACKENDS)}")
    module, cls = BACKENDS[name].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as error:
        if PACKAGES[name]:
            raise ImportError(
                f"the {name} backend needs {' and '.join(PACKAGES[name])}: "
                f"pip install 'marxbot-mj[gpu]' (docs/WARP.md) ({error})"
            ) from error
        raise


@dataclass(frozen=True)
class Simulator:
    """Which backend simulates a command's runs, and on which device. Datasets and metrics
    record both (`record`); a dataset is never resumed on another."""

    backend: str = field(
        default=DEFAULT_BACKEND,
        metadata={"help": "the simulator: mujoco (MuJoCo's batched CPU stepping, on --threads) "
                  "or warp (MuJoCo Warp on --backend-device; needs the gpu extra, docs/WARP.md)",
                  "choices": tuple(BACKENDS), "what": "backend"},
    )  # fmt: skip
    backend_device: str | None = field(
        default=None,
        metadata={"help": "the warp backend's device: cpu, cuda, cuda:N (default: Warp's, a GPU "
                  "where there is one); the mujoco backend takes none"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        validate(self)
        # Checked here, before a command writes anything, without importing (Warp's takes s).
        missing = [
            p for p in PACKAGES[self.backend] if importlib.util.find_spec(_module(p)) is None
        ]
        if missing:
            raise ValueError(
                f"the {self.backend} backend needs {' and '.join(missing)}, not installed here: "
                "pip install 'marxbot-mj[gpu]' (docs/WARP.md), or drop --backend"
            )
        if self.backend_device is not None and not PACKAGES[self.backend]:
            raise ValueError(
                f"--backend-device {self.backend_device} is for the warp backend; the "
                f"{self.backend} backend runs on the CPU's threads (--threads): drop "
                "--backend-device or add --backend warp"
            )

    def lanes(
        self, model: mujoco.MjModel, static_model: mujoco.MjModel, capacity: int, threads: int
    ) -> list[SimulationBackend]:
        lanes = backend_class(self.backend).lanes
        return lanes(model, static_model, capacity, threads, self.backend_device)

    def single(
        self, model: mujoco.MjModel, static_model: mujoco.MjModel, capacity: int, threads: int
    ) -> SimulationBackend:
        return backend_class(self.backend).single(
            model, static_model, capacity, threads, self.backend_device
        )


def record(lanes: list[SimulationBackend], simulator: Simulator) -> dict[str, Any]:
    """What a dataset and a metrics.json say made them: the backend, its device (as resolved:
    'cuda:0', not None) and the versions of its packages."""
    from importlib import metadata

    versions = {name: metadata.version(name) for name in PACKAGES[simulator.backend]}
    return {"backend": simulator.backend, **lanes[0].describe(), **versions}
