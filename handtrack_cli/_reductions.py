"""Reductions that numpy makes slow, to numpy's bit: a percentile by one partition, row percentiles that skip
NaNs in one sort, medians a column at a time (a reduction down a strided column of an (n, k) array is several
times slower than down a contiguous one). The observation stage and the landmarks' lifting use them."""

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


def row_percentiles(samples: np.ndarray, q: float) -> np.ndarray:
    """``np.nanpercentile(samples, q, axis=1)`` (linear interpolation) of rows (R, K) float64 with at least
    one finite value each, to the bit: one sort of all rows instead of numpy's loop over them."""
    s = np.sort(samples, axis=1)  # NaNs last
    n = np.isfinite(s).sum(axis=1)
    v = (n - 1) * (q / 100.0)
    lo = np.floor(v)
    top = v >= n - 1  # one value (or the 100th percentile): the largest
    i = np.where(top, n - 1, lo).astype(np.intp)
    rows = np.arange(len(s))
    below, above = s[rows, i], s[rows, np.where(top, i, i + 1)]
    g = np.where(top, 0.0, v - lo)
    return np.where(g < 0.5, below + (above - below) * g, above - (above - below) * (1.0 - g))


def column_medians(points: np.ndarray) -> np.ndarray:
    """Per-column medians (k,) of ``points`` (n, k), as ``np.median(points, axis=0)`` gives them, a column at
    a time (a reduction down a strided column is slow)."""
    return np.array([np.median(points[:, j]) for j in range(points.shape[1])])
