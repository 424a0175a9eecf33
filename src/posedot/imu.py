"""Virtual IMU: what an accelerometer and gyroscope on the body would read (paper eq. 47-48)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as quat

STANDARD_GRAVITY = 9.80665


@dataclass
class ImuReading:
    accel: np.ndarray  # (n, 3) specific force in the IMU frame, m/s^2 (+g on the up axis at rest)
    gyro: np.ndarray  # (n, 3) angular rate in the IMU frame, rad/s
    t: np.ndarray | None = None  # (n,) each reading's stamp on the IMU's clock: est.t - time_offset (float s or int64 ns)
    time_offset: float = 0.0  # s: the VirtualImu's, so that writers know whether t is a clock of its own


class VirtualImu:
    """An IMU rigidly mounted on the body.

    lever_arm: the IMU's position in the body frame, metres.
    orientation: unit quaternion [w, x, y, z] rotating IMU-frame vectors into
        the body frame (identity: IMU axes are the body axes).
    gravity: magnitude of g, m/s^2; world z is up.
    time_offset: seconds, the offset align.estimate_offset finds for a real IMU: what is
        added to its stamps to put them on the mocap's clock (one lagging the mocap by
        4.3 ms has -0.0043). The readings are stamped on that IMU's clock, t - time_offset;
        their values stay those of the motion at the pose's time (nothing is
        interpolated), so only the stamps move.
    """

    def __init__(self, lever_arm=(0.0, 0.0, 0.0), orientation=(1.0, 0.0, 0.0, 0.0), gravity: float = STANDARD_GRAVITY,
                 time_offset: float = 0.0):
        lever = np.asarray(lever_arm, dtype=float)
        q = np.asarray(orientation, dtype=float)
        if lever.shape != (3,) or not np.isfinite(lever).all():
            raise ValueError(f"lever_arm must be 3 finite numbers (x, y, z), got {lever_arm!r}")
        if q.shape != (4,) or not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1) > 1e-3:
            raise ValueError(f"orientation must be a unit quaternion (w, x, y, z), got {orientation!r}")
        if not (np.isfinite(gravity) and gravity >= 0):
            raise ValueError(f"gravity must be a non-negative number, got {gravity!r}")
        try:
            offset = float(time_offset)
        except (TypeError, ValueError):
            offset = np.nan
        if not np.isfinite(offset):
            raise ValueError(f"time_offset must be a finite number of seconds, got {time_offset!r}")
        self.lever_arm = lever
        self.orientation = q / np.linalg.norm(q)
        self.gravity = float(gravity)
        self.time_offset = offset

    def stamps(self, t) -> np.ndarray:
        """Capture times t (float s or int64 ns) on the IMU's clock: t - time_offset, in t's own units."""
        t = np.asarray(t)
        if np.issubdtype(t.dtype, np.integer):  # ns stay exact integers: the offset rounded to 1 ns
            return t.astype(np.int64) - np.int64(round(self.time_offset * 1e9))
        return t - self.time_offset if self.time_offset else t.copy()

    def measure(self, est) -> ImuReading:
        """Specific force (eq. 47) and angular rate from posedot Estimates, in the IMU frame, stamped on the IMU's clock."""
        v, omega, a, alpha = est.v, est.omega, est.a, est.alpha
        g_body = quat.rotate_inverse(est.q, np.broadcast_to([0.0, 0.0, self.gravity], v.shape))
        r = self.lever_arm
        f = a + np.cross(omega, v) + np.cross(alpha, r) + np.cross(omega, np.cross(omega, r)) + g_body
        qi = np.broadcast_to(self.orientation, est.q.shape)
        t = getattr(est, "t", None)  # duck-typed inputs without times (a test's namespace) get no stamps
        return ImuReading(accel=quat.rotate_inverse(qi, f), gyro=quat.rotate_inverse(qi, omega),
                          t=None if t is None else self.stamps(t), time_offset=self.time_offset)

    def covariances(self, est) -> tuple[np.ndarray, np.ndarray]:
        """(gyro, accel) covariances, (n, 3, 3) each in the IMU frame, of measure()'s readings: first-order
        propagation of σ_v, σ_ω, σ_a, σ_α through eq. 47, each component taken as independent and the
        orientation's error left out (it enters only through g_body).

        With f = a + ω×v + α×r + ω×(ω×r) + g_body:
        ∂f/∂a = I, ∂f/∂v = [ω]×, ∂f/∂α = −[r]×, ∂f/∂ω = −[v]× + (ω·r) I + ω rᵀ − 2 r ωᵀ.
        """
        v, omega = est.v, est.omega
        r = np.broadcast_to(self.lever_arm, v.shape)
        eye = np.eye(3)
        d_omega = -_skew(v) + np.einsum("n,ij->nij", np.einsum("ni,ni->n", omega, r), eye) \
            + np.einsum("ni,nj->nij", omega, r) - 2.0 * np.einsum("ni,nj->nij", r, omega)
        accel = _diag(est.sigma_a) + _sandwich(_skew(omega), est.sigma_v) + _sandwich(d_omega, est.sigma_omega) \
            + _sandwich(-_skew(r), est.sigma_alpha)
        gyro = _diag(est.sigma_omega)
        to_imu = quat.to_matrix(self.orientation).T  # IMU-frame vectors are R^T times body-frame ones
        return to_imu @ gyro @ to_imu.T, to_imu @ accel @ to_imu.T


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]×, (n, 3, 3), such that [v]× u = v × u."""
    s = np.zeros((*v.shape[:-1], 3, 3))
    s[..., 0, 1], s[..., 0, 2], s[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    s[..., 1, 0], s[..., 2, 0], s[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return s


def _diag(sigma: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ij->nij", sigma**2, np.eye(3))


def _sandwich(jac: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """J diag(σ²) Jᵀ per row."""
    return np.einsum("nij,nj,nkj->nik", jac, sigma**2, jac)
