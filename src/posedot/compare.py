"""Compare estimates with a real IMU: its gyroscope (the paper's Section 4.2 experiment) and its accelerometer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batch import Estimates
from .imu import STANDARD_GRAVITY, VirtualImu, _skew
from .smoother_settings import default_max_gap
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
    """Valid estimates whose centred window is not cut by a segment end (dropout, gap, file end); for the
    smoother, those at least its lag (and 0.05 s) from one, where it has settled and sees its whole lag."""
    t = seconds(est.t)
    present = np.isfinite(est.q).all(axis=1)
    smoother = est.method == "smoother"
    if max_gap is None:
        max_gap = default_max_gap(est.window) if smoother else est.window
    n = len(t)
    brk = np.zeros(n, dtype=bool)
    brk[0] = True
    brk[1:] = ~present[1:] | ~present[:-1] | (np.diff(t) > max_gap)
    seg = np.cumsum(brk)
    first = np.full(seg[-1] + 1, np.inf)
    last = np.full(seg[-1] + 1, -np.inf)
    np.minimum.at(first, seg[present], t[present])
    np.maximum.at(last, seg[present], t[present])
    half = max(est.window, 0.05) if smoother else est.window / 2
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


@dataclass
class AccelComparison:
    window: float
    samples: int  # samples compared
    rms: float  # RMS residual over all three axes, m/s^2, after the lever arm and bias fit
    rms_axis: np.ndarray  # (3,)
    bias: np.ndarray  # (3,) the fitted constant accel - model, m/s^2
    lever_arm: np.ndarray  # (3,) the fitted accelerometer position in the body frame, m; NaN if the motion cannot tell it


def lever_arm_matrix(omega: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(n, 3, 3) M with α×r + ω×(ω×r) = M r: [α]× + [ω]×[ω]×, so that the lever-arm term is linear in r."""
    w = _skew(omega)
    return _skew(alpha) + w @ w


def compare_accel(est: Estimates, accel: np.ndarray, mask: np.ndarray | None = None, gravity: float = STANDARD_GRAVITY) -> AccelComparison:
    """RMS of an accelerometer (body-frame axes, m/s^2) against the specific force of eq. 47, its unknown
    lever arm r and a constant bias b fitted by least squares: accel ≈ f(r=0) + M r + b.

    The fit takes the 6 numbers from all compared samples at once. When the rotation does not
    excite every axis (M rank-deficient: pure translation, one rotation axis) r is not determined:
    lever_arm is then NaN and the residual that of the smallest r that fits. With no sample to
    compare, samples is 0 and the figures are NaN.
    """
    use = interior(est) if mask is None else mask
    use = use & np.isfinite(accel).all(axis=1)
    nan3 = np.full(3, np.nan)
    if not use.any():
        return AccelComparison(est.window, 0, np.nan, nan3, nan3, nan3)
    sub = est.take(use)
    f0 = VirtualImu(gravity=gravity).measure(sub).accel  # the body origin's specific force
    m = lever_arm_matrix(sub.omega, sub.alpha)
    n = len(f0)
    design = np.concatenate([m, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    target = (accel[use] - f0).reshape(3 * n)
    x, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
    err = (target - design @ x).reshape(n, 3)
    return AccelComparison(
        window=est.window,
        samples=n,
        rms=float(np.sqrt(np.mean(err**2))),
        rms_axis=np.sqrt(np.mean(err**2, axis=0)),
        bias=x[3:],
        lever_arm=x[:3] if rank == 6 else nan3,
    )
