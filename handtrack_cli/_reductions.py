"""Reductions of the observation stage that numpy makes slow: a percentile by one partition, medians a column at a
time (a reduction down a strided column of an (n, k) array is several times slower than down a contiguous one)."""

from __future__ import annotations

import numpy as np


def percentile(values: np.ndarray, q: float) -> float:
    """The ``q``-th percentile (0-100, linear interpolation: ``np.percentile``'s default) of ``values`` (n,),
    n >= 1, as a float64 (one partition; ``np.percentile`` costs ten times as much on a blob's depths)."""
    a = np.asarray(values).ravel()
    v = q / 100.0 * (a.size - 1)
    lo = int(np.floor(v))
    hi = min(lo + 1, a.size - 1)
    part = np.partition(a, (lo, hi) if hi > lo else lo)
    below, above, g = float(part[lo]), float(part[hi]), v - lo
    return below + (above - below) * g if g < 0.5 else above - (above - below) * (1.0 - g)


def column_medians(points: np.ndarray) -> np.ndarray:
    """Per-column medians (k,) of ``points`` (n, k), as ``np.median(points, axis=0)`` gives them, a column at
    a time (a reduction down a strided column is slow)."""
    return np.array([np.median(points[:, j]) for j in range(points.shape[1])])
