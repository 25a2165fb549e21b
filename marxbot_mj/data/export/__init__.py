"""Exports of a dataset to the layouts other robot-learning tools read (docs/EXPORT.md):

* `lerobot` — LeRobot's dataset format v3.0 (parquet + JSON), written with pyarrow and pandas;
* `robomimic` — robomimic's HDF5 layout, written with h5py.

Both read the dataset once through `marxbot_mj.data.dataset.Dataset` (`source.py`), derive the same
per-step columns (action, reward, done; `source.Episodes`) and write into a staging path that
replaces `out` only when complete (`staging.py`), so a crash never leaves half an export there.
The writers' packages are the optional extra `export`; they are imported only when used.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from marxbot_mj.data.export.config import ACTIONS, FORMATS, ExportConfig, ExportError

__all__ = ["ACTIONS", "FORMATS", "ExportConfig", "ExportError", "export"]


def export(dataset: str | Path, out: str | Path, config: ExportConfig, *, overwrite: bool = False):
    """Write dataset folder `dataset` to `out` in `config.format`; returns a short summary."""
    from marxbot_mj.data.export.source import read_source
    from marxbot_mj.data.export.staging import staged_file, staged_folder

    started = time.perf_counter()
    out = Path(out)
    writer = _writer(config.format)
    if writer.OUTPUT is None:
        if out.suffix not in (".hdf5", ".h5"):
            raise ExportError(f"robomimic writes one HDF5 file: give --out FILE.hdf5, not {out}")
        where = staged_file(
            out, f"a {config.format} export", overwrite=overwrite, is_ours=writer.is_export
        )
    else:
        where = staged_folder(out, writer.OUTPUT, overwrite=overwrite)
    episodes = read_source(dataset, action=config.action, split=config.split)  # verified
    with where as stage:
        writer.write(episodes, stage, config)
    summary: dict[str, Any] = {
        "format": config.format,
        "out": str(out),
        "episodes": episodes.count,
        "frames": episodes.frames,
        "seconds": round(time.perf_counter() - started, 2),
        "megabytes": round(_size(out) / 2**20, 1),
    }
    return summary


def _writer(name: str):
    """The writer module of format `name`, with a clear error where its packages are missing."""
    try:
        if name == "lerobot":
            from marxbot_mj.data.export import lerobot as module
        else:
            from marxbot_mj.data.export import robomimic as module
    except ImportError as error:
        raise ExportError(
            f"the {name} export needs {error.name}, which is not installed: "
            "pip install 'marxbot-mj[export]'"
        ) from None
    return module


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
