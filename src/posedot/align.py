"""Aligning a reference (an IMU, another tracker) with the estimates in time: association and a constant offset.

Convention (evo's): the offset is added to the reference's timestamps, so a
reference sample stamped t_ref belongs at t_ref + offset on the estimates' clock.
A gyroscope that lags the mocap by 4.3 ms needs an offset of -4.3 ms.
"""

from __future__ import annotations

import numpy as np

DEFAULT_MAX_DIFF = 0.01  # s: as evo's --t_max_diff
MAX_LAG = 0.05  # s: the offsets estimate_offset searches, ±


def interpolate_at(t_ref, values, t, max_diff: float = DEFAULT_MAX_DIFF) -> np.ndarray:
    """values (n, k) sampled at t_ref, linearly interpolated at t; NaN where the nearest reference sample is
    over max_diff away, outside the reference's span, or next to a NaN."""
    t_ref = np.asarray(t_ref, np.float64)
    t = np.asarray(t, np.float64)
    values = np.asarray(values, np.float64).reshape(len(t_ref), -1)
    if len(t_ref) == 0:
        return np.full((len(t), values.shape[1]), np.nan)
    order = np.argsort(t_ref, kind="stable")
    t_ref, values = t_ref[order], values[order]
    right = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    left = np.clip(right - 1, 0, len(t_ref) - 1)
    nearest = np.minimum(np.abs(t_ref[left] - t), np.abs(t_ref[right] - t))
    out = np.stack([np.interp(t, t_ref, values[:, k], left=np.nan, right=np.nan) for k in range(values.shape[1])], axis=1)
    out[nearest > max_diff] = np.nan
    out[~(np.isfinite(values[left]).all(axis=1) & np.isfinite(values[right]).all(axis=1))] = np.nan
    return out


def _correlation(t, mag, t_ref, mag_ref, offset: float, max_diff: float) -> float:
    other = interpolate_at(t_ref + offset, mag_ref, t, max_diff)[:, 0]
    ok = np.isfinite(mag) & np.isfinite(other)
    if ok.sum() < 10:
        return -np.inf
    a, b = mag[ok] - mag[ok].mean(), other[ok] - other[ok].mean()
    denom = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 0 else -np.inf


def estimate_offset(t, rate, t_ref, rate_ref, max_lag: float = MAX_LAG, max_diff: float = DEFAULT_MAX_DIFF) -> float:
    """The offset (s) to add to the reference's times that best lines up |rate_ref| with |rate| (e.g. |gyro| with |ω|).

    Magnitudes do not depend on either sensor's frame, so the frames need not be
    aligned first. Maximises their correlation over ±max_lag: in 1 ms steps, then
    0.05 ms steps about the best. NaN if too few samples overlap.
    """
    t, t_ref = np.asarray(t, np.float64), np.asarray(t_ref, np.float64)
    mag = np.linalg.norm(np.asarray(rate, np.float64).reshape(len(t), -1), axis=1)
    mag_ref = np.linalg.norm(np.asarray(rate_ref, np.float64).reshape(len(t_ref), -1), axis=1)[:, None]
    best, best_c = np.nan, -np.inf
    for step, span in ((1e-3, max_lag), (5e-5, 1e-3)):
        centre = 0.0 if np.isnan(best) else best
        for offset in centre + np.arange(-span, span + step / 2, step):
            c = _correlation(t, mag, t_ref, mag_ref, float(offset), max_diff)
            if c > best_c:
                best, best_c = float(offset), c
        if np.isnan(best):
            return np.nan
    return best
