"""Why a recording gave few estimates: its sampling, and the smallest window that would estimate it."""

from __future__ import annotations

import math

import numpy as np

from .batch import estimate
from .timebase import seconds

_STEPS = (2, 2.5, 3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 32, 40, 50, 64)  # candidate windows, in median sample periods
_PROBE_ROWS = 20_000  # rows the search estimates: enough for any rate, and fast


def median_period(t, present=None) -> float:
    """The median step between consecutive present samples, in seconds (NaN with fewer than 2)."""
    secs = seconds(t) if present is None else seconds(t)[np.asarray(present, bool)]
    return float(np.median(np.diff(secs))) if len(secs) > 1 else math.nan


def _round_up(x: float) -> float:
    """x rounded up to two significant digits: a window to type."""
    exp = math.floor(math.log10(x)) - 1
    return math.ceil(x / 10.0**exp - 1e-9) * 10.0**exp


def smallest_window(t, present=None, mode: str = "centered", min_samples: int = 3, want: float = 0.9) -> float | None:
    """The smallest window Δt (s, two significant digits) whose estimates are valid for at least `want` of the present rows.

    Tries multiples of the median period on the first rows; None if even 64 periods do not do it.
    """
    present = np.ones(len(t), bool) if present is None else np.asarray(present, bool)
    t, present = np.asarray(t)[:_PROBE_ROWS], present[:_PROBE_ROWS]  # dropouts kept: they split windows, as in the estimate
    period = median_period(t, present)
    if not (present.sum() >= min_samples and period > 0):
        return None
    p, q = np.zeros((len(t), 3)), np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    for k in _STEPS:
        window = _round_up(k * period)
        if estimate(t, p, q, window=window, mode=mode, min_samples=min_samples, valid=present).valid[present].mean() >= want:
            return window
    return None
