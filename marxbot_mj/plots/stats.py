"""Time-resolved statistics free of survivor bias, and what the figures read off a dataset.

A run ends 1 s after it reaches the goal, so a plain per-step median over the runs still going
would be computed over ever fewer (slow, bad) runs. Instead every finished run holds its final
value until the longest run ends.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from marxbot_mj.data.dataset import Dataset

QUANTILES = (0.10, 0.25, 0.50, 0.75, 0.90)  # rows of `error_bands`: decile, quartile, median, ...


def hold_final(values_per_run: Sequence[np.ndarray], length: int | None = None) -> np.ndarray:
    """(runs, T): run i's values (T_i,) followed by its last value up to T, where T is the
    longest run's length or `length` (at least that long), so that two sets share a time axis."""
    if not values_per_run:
        raise ValueError("hold_final needs at least one run")
    longest = max(len(v) for v in values_per_run)
    if length is not None and length < longest:
        raise ValueError(f"length {length} is shorter than the longest run ({longest} steps)")
    held = np.empty((len(values_per_run), longest if length is None else length))
    for i, values in enumerate(values_per_run):
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 1 or len(values) == 0:
            raise ValueError(f"run {i}: expected a non-empty (T,) array, got shape {values.shape}")
        held[i, : len(values)] = values
        held[i, len(values) :] = values[-1]
    return held


def error_bands(errors_per_run: Sequence[np.ndarray], length: int | None = None) -> np.ndarray:
    """(5, T) quantiles over runs at every step, rows in QUANTILES order (10, 25, 50, 75, 90 %).

    A finished run holds its final value until the longest run ends (or until `length` steps),
    so the statistics at a late step are over all runs, not only the slow survivors.
    """
    return np.quantile(hold_final(errors_per_run, length), QUANTILES, axis=0)


def longest_run(datasets: Sequence[Dataset]) -> int:
    """Steps of the longest run over all datasets."""
    return max(int(np.diff(ds.episode_ends, prepend=0).max()) for ds in datasets)


def per_run(ds: Dataset, key: str) -> list[np.ndarray]:
    """A step key split into runs: list of (T_i, ...) arrays."""
    values = ds.steps(keys=[key])[key]
    return np.split(values, ds.episode_ends[:-1])


def final_offsets(ds: Dataset) -> np.ndarray:
    """(runs, 2) final position minus goal position (m)."""
    return ds.runs["final_pose"][:, :2] - ds.runs["goal_pose"][:, :2]


def station(ds: Dataset) -> str:
    return str(ds.config.get("station", "mono"))


def station_size(ds: Dataset) -> float:
    """The station's scale in the runs (a scaled variant), 1 for the reference station."""
    return float(ds.config.get("station_scale", 1.0))


def initial_poses(ds: Dataset) -> str:
    return str(ds.config.get("initial_poses", "uniform"))


def describe(ds: Dataset) -> str:
    """'60 runs, mono station' for titles."""
    return f"{ds.num_runs} runs, {station(ds)}chrome station"


def reached_text(ds: Dataset) -> str:
    reached = int(ds.runs["reached"].sum())
    return f"{reached} of {ds.num_runs} reached the goal within 1 mm / 0.5°"
