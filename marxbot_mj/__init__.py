"""marxbot-mj: the marXbot and its docking station in MuJoCo, for learning by imitation.

Simulation and data only: this package never imports torch or `training`.
"""

import ctypes.util
import os
import sys
from importlib import import_module
from typing import Any

__version__ = "0.1.0"
__all__ = ["load", "TASKS"]


def _headless_renderer() -> None:
    """Without a display, dm_control would try GLFW first and warn that DISPLAY is missing:
    pick a headless renderer instead (EGL, else OSMesa, else none), unless the user chose one."""
    if "MUJOCO_GL" in os.environ or sys.platform != "linux":
        return
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            return
    os.environ["MUJOCO_GL"] = "disable"


_headless_renderer()


def __getattr__(name: str) -> Any:
    # Lazy, so `import marxbot_mj.expert.law` does not compile a MuJoCo model.
    if name in ("load", "TASKS"):
        return getattr(import_module("marxbot_mj.episode.environment"), name)
    raise AttributeError(name)
