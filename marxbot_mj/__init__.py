"""marxbot-mj: the marXbot and its docking station in MuJoCo, for learning by imitation.

Simulation and data only: this package never imports torch or `training`.
"""

from importlib import import_module
from typing import Any

__version__ = "0.1.0"
__all__ = ["load", "TASKS"]


def __getattr__(name: str) -> Any:
    # Lazy, so `import marxbot_mj.expert` does not compile a MuJoCo model.
    if name in ("load", "TASKS"):
        return getattr(import_module("marxbot_mj.tasks"), name)
    raise AttributeError(name)
