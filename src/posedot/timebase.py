"""Timestamps: float seconds or int64 nanoseconds, on any epoch.

Windows are decided on the timestamps exactly as given: integer nanoseconds
compare exactly, and float seconds compare through the rounded difference
fl(t_j - t_i), which is exact for nearby floats (Sterbenz), so a stream on a
Unix epoch and the same stream shifted to start at 0 get the same windows.
Local times are always differences from a nearby sample, never absolute times.
"""

from __future__ import annotations

import numpy as np


def is_ns(t: np.ndarray) -> bool:
    return np.issubdtype(np.asarray(t).dtype, np.integer)


def as_keys(t) -> np.ndarray:
    """Timestamps as an int64 (ns) or float64 (s) array."""
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.integer):
        return t.astype(np.int64, copy=False)
    return t.astype(np.float64, copy=False)


def span(seconds: float, ns: bool):
    """A duration in the units of the keys."""
    return int(round(seconds * 1e9)) if ns else float(seconds)


def elapsed(keys: np.ndarray, origin) -> np.ndarray:
    """Seconds from origin to keys (keys - origin), exact before the one rounding."""
    d = np.asarray(keys) - origin
    if np.issubdtype(d.dtype, np.integer):
        return d.astype(np.float64) * 1e-9
    return d.astype(np.float64, copy=False)


def _lower_bound(keys: np.ndarray, back) -> np.ndarray:
    """First j with keys[i] - keys[j] <= back, for every i (keys increasing)."""
    lo = np.searchsorted(keys, keys - back, side="left")
    if np.issubdtype(keys.dtype, np.integer):
        return lo
    idx = np.arange(len(keys))
    while True:  # fix the rounding of keys - back; converges in a step or two
        down = (lo > 0) & (keys - keys[np.maximum(lo - 1, 0)] <= back)
        up = (lo < idx) & (keys - keys[np.minimum(lo, idx)] > back)
        if not (down.any() or up.any()):
            return lo
        lo = lo - down + up


def _upper_bound(keys: np.ndarray, fwd) -> np.ndarray:
    """One past the last j with keys[j] - keys[i] <= fwd."""
    hi = np.searchsorted(keys, keys + fwd, side="right")
    if np.issubdtype(keys.dtype, np.integer):
        return hi
    n = len(keys)
    idx = np.arange(n)
    while True:
        up = (hi < n) & (keys[np.minimum(hi, n - 1)] - keys <= fwd)
        down = (hi > idx + 1) & (keys[np.maximum(hi - 1, 0)] - keys > fwd)
        if not (down.any() or up.any()):
            return hi
        hi = hi + up - down


def window_bounds(keys: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray, back, fwd):
    """[lo, hi) of the samples j of i's segment with -back <= t_j - t_i <= fwd."""
    lo = np.maximum(_lower_bound(keys, back), seg_start)
    hi = np.minimum(_upper_bound(keys, fwd), seg_end)
    return lo, hi
