"""Timestamps: float seconds or int64 nanoseconds, on any epoch.

Windows are decided on the timestamps exactly as given: integer nanoseconds
compare exactly, and float seconds compare through the rounded difference
fl(t_j - t_i), which is exact for nearby floats (Sterbenz), so a stream on a
Unix epoch and the same stream shifted to start at 0 get the same windows.
Local times are always differences from a nearby sample, never absolute times.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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


@njit(cache=True)
def window_bounds(keys, seg_start, seg_end, back, fwd):
    """[lo, hi) of the samples j of i's segment with t_i - t_j <= back and t_j - t_i <= fwd.

    Differences are taken in the keys' own type, as everywhere in posedot.
    Two pointers sweep forward: O(n).
    """
    n = len(keys)
    lo = np.empty(n, dtype=np.int64)
    hi = np.empty(n, dtype=np.int64)
    a = 0
    b = 0
    for i in range(n):
        if a < seg_start[i]:
            a = seg_start[i]
        while keys[i] - keys[a] > back:
            a += 1
        if b < i + 1:
            b = i + 1
        while b < seg_end[i] and keys[b] - keys[i] <= fwd:
            b += 1
        lo[i] = a
        hi[i] = b
    return lo, hi
