"""Feature statistics as LeRobot stores them: per episode (meta/episodes) and overall (stats.json).

Each statistic has the feature's shape ((1,) for a scalar), computed over the frame axis in
float64: min, max, mean, std (population, as LeRobot's) and count; the overall statistics also
hold the quantiles q01, q10, q50, q90, q99. Ours are exact (numpy's linear interpolation between
order statistics) where LeRobot's writer estimates them from histograms, and the overall ones are
computed over all frames rather than aggregated from per-episode estimates.

One pass over blocks of columns copied contiguous along the frames (numpy reduces and sorts along
the last axis several times faster than along the first), each block at most ~128 MB in float64.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
_BLOCK_VALUES = 1 << 24  # values per block of columns


def feature_stats(
    x: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(per episode, overall) statistics of (T, *shape) `x`, whose episode e is rows
    starts[e] .. starts[e] + lengths[e] - 1 (every length >= 1, episodes back to back).

    Per episode: min, max, mean, std (E, *shape), count (E, 1). Overall: the same (*shape)
    with count (1,), and the quantiles."""
    shape = x.shape[1:] or (1,)
    flat = x.reshape(len(x), -1)
    n = lengths.astype(np.float64)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("min", "max", "sum", "sumsq")}
    quantiles: list[list[np.ndarray]] = [[] for _ in QUANTILES]
    # Radix sort (numpy's "stable" for 8- and 16-bit types) for the colours and flags.
    kind = "stable" if x.dtype.itemsize <= 2 else None
    width = max(1, _BLOCK_VALUES // max(len(x), 1))
    for first in range(0, flat.shape[1], width):
        cols = np.ascontiguousarray(flat[:, first : first + width].T)  # (D, T)
        parts["min"].append(np.minimum.reduceat(cols, starts, axis=1).astype(np.float64))
        parts["max"].append(np.maximum.reduceat(cols, starts, axis=1).astype(np.float64))
        wide = cols.astype(np.float64)
        parts["sum"].append(np.add.reduceat(wide, starts, axis=1))
        # E[x^2] - mean^2 is exact enough here: our values are small, or integers whose squares
        # and sums float64 holds exactly (the index columns).
        np.square(wide, out=wide)
        parts["sumsq"].append(np.add.reduceat(wide, starts, axis=1))
        del wide
        cols.sort(axis=1, kind=kind)
        for out, value in zip(quantiles, _sorted_quantiles(cols), strict=True):
            out.append(value)
    lo, hi, s1, s2 = (np.concatenate(parts[k]).T for k in ("min", "max", "sum", "sumsq"))
    mean = s1 / n[:, None]
    e = len(starts)
    per_episode = {
        "min": lo.reshape(e, *shape),
        "max": hi.reshape(e, *shape),
        "mean": mean.reshape(e, *shape),
        "std": np.sqrt(np.maximum(s2 / n[:, None] - mean**2, 0)).reshape(e, *shape),
        "count": lengths.astype(np.int64)[:, None],
    }
    total = float(n.sum())
    overall_mean = s1.sum(axis=0) / total
    overall = {
        "min": lo.min(axis=0).reshape(shape),
        "max": hi.max(axis=0).reshape(shape),
        "mean": overall_mean.reshape(shape),
        "std": np.sqrt(np.maximum(s2.sum(axis=0) / total - overall_mean**2, 0)).reshape(shape),
        "count": np.array([len(x)], dtype=np.int64),
    }
    for key, values in zip(QUANTILE_KEYS, quantiles, strict=True):
        overall[key] = np.concatenate(values).reshape(shape)
    return per_episode, overall


def _sorted_quantiles(ordered: np.ndarray) -> list[np.ndarray]:
    """numpy's default ("linear") quantiles, float64, of rows sorted along the last axis."""
    n = ordered.shape[1]
    values = []
    for q in QUANTILES:
        position = n * q + (1 - q) - 1  # numpy's virtual index for the linear method
        below = min(max(int(np.floor(position)), 0), n - 1)
        above = min(below + 1, n - 1)
        t = position - np.floor(position)
        a, b = ordered[:, below].astype(np.float64), ordered[:, above].astype(np.float64)
        # numpy's lerp: from the nearer end, so that t close to 1 lands on b exactly.
        values.append(a + (b - a) * t if t < 0.5 else b - (b - a) * (1 - t))
    return values
