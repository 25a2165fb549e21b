"""Where the MJCF files are: installed as `marxbot_mj/mjcf/`, or `mjcf/` in a source tree."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def mjcf_dir() -> Path:
    """The folder holding the MJCF files, installed (`marxbot_mj.mjcf`) or in a source tree."""
    try:
        installed = Path(str(resources.files("marxbot_mj.mjcf")))
        if (installed / "marxbot.xml").exists():
            return installed
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parents[2] / "mjcf"
