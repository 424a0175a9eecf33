"""Timestamps: float seconds or int64 nanoseconds, on any epoch, and window membership.

Windows are decided on the timestamps as given: differences are taken in the
keys' own type, fl(t_j - t_i) for floats (exact for nearby floats, Sterbenz),
so a stream on a Unix epoch and the same stream shifted to start at 0 get the
same windows. Local times are always differences from a nearby sample.

The paper's windows are intervals of real numbers: on a uniform grid where
Δt/2 is a whole number of periods both edge samples are in. Stored stamps are
rounded (float seconds to an ulp of |t|, integer ns to 1 ns), so an edge
sample is in when it is within that resolution of the edge (`beyond`).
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


def seconds(t) -> np.ndarray:
    """Timestamps as float64 seconds (int ns / 1e9): for plots, rates and reports, not for windows."""
    a = np.asarray(t)
    return a.astype(np.float64) * 1e-9 if is_ns(a) else a.astype(np.float64)


def span(seconds: float, ns: bool):
    """A duration in the units of the keys."""
    return int(round(seconds * 1e9)) if ns else float(seconds)


def elapsed(keys: np.ndarray, origin) -> np.ndarray:
    """Seconds from origin to keys (keys - origin), exact before the one rounding."""
    d = np.asarray(keys) - origin
    if np.issubdtype(d.dtype, np.integer):
        return d.astype(np.float64) * 1e-9
    return d.astype(np.float64, copy=False)


#: Float stamps: a sample within EDGE_ULPS·eps·max(|t_i|, |t_j|, reach) of a window's edge is
#: on it. Each stamp carries up to half an ulp of rounding (a little more if built as
#: t0 + k·dt), so the stored difference of two grid times is off by up to ~1 ulp; 2·eps·|t|
#: is 2-4 ulps (7.5e-7 s at Unix-epoch times, far below any mocap period). Being relative,
#: it is the one rule that depends on the epoch: samples closer than that to an edge are
#: ties that only exact arithmetic, or integer ns, can tell apart.
EDGE_ULPS = 2
EDGE_REL = EDGE_ULPS * 2.0**-52
#: Integer ns: stamps of a grid whose period is not a whole number of ns (120, 240,
#: 360 Hz) are rounded to 1 ns, so their differences are off by up to 1 ns.
EDGE_NS = 1


def edge_resolution(ns: bool):
    """(rel, res) for `beyond`: the timestamps' own resolution, relative (float s) or absolute (ns)."""
    return (0.0, EDGE_NS) if ns else (EDGE_REL, 0.0)


@njit(cache=True, inline="always")
def beyond(later, earlier, reach, rel, res):
    """later - earlier > reach by more than the timestamps' resolution (real arithmetic's answer)."""
    d = later - earlier
    if rel == 0.0:
        return d > reach + res
    return d > reach + rel * max(abs(later), abs(earlier), abs(reach))


@njit(cache=True)
def sample_bounds(seg_start, seg_end, back_n, fwd_n):
    """[lo, hi) of windows of back_n samples before and fwd_n after each target, within its segment."""
    n = len(seg_start)
    lo = np.empty(n, dtype=np.int64)
    hi = np.empty(n, dtype=np.int64)
    for i in range(n):
        lo[i] = max(seg_start[i], i - back_n)
        hi[i] = min(seg_end[i], i + fwd_n + 1)
    return lo, hi


@njit(cache=True)
def window_bounds(keys, seg_start, seg_end, back, fwd, rel, res):
    """[lo, hi) of the samples j of i's segment with t_i - t_j <= back and t_j - t_i <= fwd.

    Both tests are `beyond`'s: up to the timestamps' resolution. Two pointers
    sweep forward: O(n).
    """
    n = len(keys)
    lo = np.empty(n, dtype=np.int64)
    hi = np.empty(n, dtype=np.int64)
    a = 0
    b = 0
    for i in range(n):
        if a < seg_start[i]:
            a = seg_start[i]
        while beyond(keys[i], keys[a], back, rel, res):
            a += 1
        if b < i + 1:
            b = i + 1
        while b < seg_end[i] and not beyond(keys[b], keys[i], fwd, rel, res):
            b += 1
        lo[i] = a
        hi[i] = b
    return lo, hi
