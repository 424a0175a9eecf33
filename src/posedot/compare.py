"""Compare estimates with a real IMU's gyroscope (the paper's Section 4.2 experiment)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batch import Estimates
from .timebase import seconds


@dataclass
class GyroComparison:
    window: float
    samples: int  # samples compared
    rms: float  # RMS error over all three axes, rad/s
    rms_axis: np.ndarray  # (3,)
    bias: np.ndarray  # (3,) median(gyro - omega), removed before the RMS
    coverage: float  # fraction of the per-axis residuals (bias removed) within ±2 sigma_omega


def interior(est: Estimates, max_gap: float | None = None) -> np.ndarray:
    """Valid estimates whose centred window is not cut by a segment end (dropout, gap, file end)."""
    t = seconds(est.t)
    present = np.isfinite(est.q).all(axis=1)
    max_gap = est.window if max_gap is None else max_gap
    n = len(t)
    brk = np.zeros(n, dtype=bool)
    brk[0] = True
    brk[1:] = ~present[1:] | ~present[:-1] | (np.diff(t) > max_gap)
    seg = np.cumsum(brk)
    first = np.full(seg[-1] + 1, np.inf)
    last = np.full(seg[-1] + 1, -np.inf)
    np.minimum.at(first, seg[present], t[present])
    np.maximum.at(last, seg[present], t[present])
    half = est.window / 2
    return est.valid & (t - first[seg] >= half) & (last[seg] - t >= half)


def compare_gyro(est: Estimates, gyro: np.ndarray, mask: np.ndarray | None = None) -> GyroComparison:
    """RMS of omega against a gyroscope in the same frame, after removing the gyro's median bias.

    With no sample to compare, samples is 0 and the figures are NaN.
    """
    use = interior(est) if mask is None else mask
    use = use & np.isfinite(gyro).all(axis=1)
    if not use.any():
        nan3 = np.full(3, np.nan)
        return GyroComparison(est.window, 0, np.nan, nan3, nan3, np.nan)
    diff = gyro[use] - est.omega[use]
    bias = np.median(diff, axis=0)
    err = diff - bias
    return GyroComparison(
        window=est.window,
        samples=int(use.sum()),
        rms=float(np.sqrt(np.mean(err**2))),
        rms_axis=np.sqrt(np.mean(err**2, axis=0)),
        bias=bias,
        coverage=float(np.mean(np.abs(err) <= 2 * est.sigma_omega[use])),
    )
