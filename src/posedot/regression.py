"""Windowed constant-acceleration regression (Sittel, Müller & Burgard 2013, Alg. 1-2).

Pure functions on numpy arrays, shared by the batch and the streaming
estimators. A window is summarised by a vector of ``N_FEATURES`` sums over its
samples, taken in a local frame: times ``u = (t - anchor) / h`` and values
``y = x - x_anchor`` on the 7 pose channels (px, py, pz, qw, qx, qy, qz).
The sums are additive, so a window is a difference of prefix sums and a
sliding window is an add/remove update. Keeping anchor and scale local keeps
every sum O(1) in magnitude, whatever the epoch of the timestamps.

Layout of a feature vector:

- ``[0:5]``   Σ u^k, k = 0..4
- ``[5:26]``  Σ y_c u^m, channel-major (c = 0..6, m = 0..2)
- ``[26:32]`` Σ y_i y_j over position pairs (residual covariance)
- ``[32:42]`` Σ y_i y_j over quaternion pairs
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .quaternion import to_matrix

N_CHANNELS = 7
_POS_PAIRS = [(i, j) for i in range(3) for j in range(i, 3)]
_QUAT_PAIRS = [(i, j) for i in range(3, 7) for j in range(i, 7)]
_PAIRS = _POS_PAIRS + _QUAT_PAIRS
_PI = np.array([i for i, _ in _PAIRS])
_PJ = np.array([j for _, j in _PAIRS])
_Y0 = 5
_YY0 = _Y0 + 3 * N_CHANNELS
N_FEATURES = _YY0 + len(_PAIRS)

# (row, column) of each pair's entry in the symmetric 3x3 / 4x4 covariance
_POS_IDX = np.array(_POS_PAIRS)
_QUAT_IDX = np.array(_QUAT_PAIRS) - 3

#: A window is degenerate when det(G) < DEGENERATE_DET * G00*G11*G22, for the
#: normal matrix G of the fit about the target time. The ratio lies in [0, 1]
#: (Hadamard) and does not change with the time unit or the window length.
DEGENERATE_DET = 1e-8


def features(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per-sample feature rows for local times u (m,) and local values y (m, 7)."""
    m = u.shape[0]
    out = np.empty((m, N_FEATURES))
    u2 = u * u
    out[:, 0] = 1.0
    out[:, 1] = u
    out[:, 2] = u2
    out[:, 3] = u2 * u
    out[:, 4] = u2 * u2
    yv = out[:, _Y0:_YY0].reshape(m, N_CHANNELS, 3)
    yv[:, :, 0] = y
    np.multiply(y, u[:, None], out=yv[:, :, 1])
    np.multiply(y, u2[:, None], out=yv[:, :, 2])
    np.multiply(y[:, _PI], y[:, _PJ], out=out[:, _YY0:])
    return out


@dataclass
class WindowFit:
    """Least-squares fit of x(t) = x0 + v t + a t²/2 on each channel, about each target time."""

    n: np.ndarray  # samples in the window, int (k,)
    valid: np.ndarray  # bool (k,)
    d1: np.ndarray  # first derivative per channel (k, 7)
    d2: np.ndarray  # second derivative per channel (k, 7)
    # per-sample residual covariance of the channels, (k,3,3) position and (k,4,4) quaternion
    cov_p: np.ndarray
    cov_q: np.ndarray
    # covariance factors per unit residual variance: var(d1), var(d2), cov(d1, d2),
    # cov(d1, sample at target), cov(d2, sample at target)
    c11: np.ndarray
    c22: np.ndarray
    c12: np.ndarray
    c10: np.ndarray
    c20: np.ndarray


def fit_windows(sums: np.ndarray, delta: np.ndarray, h: float, min_samples: int = 3) -> WindowFit:
    """Solve the regressions of windows given by their feature sums.

    sums: (k, N_FEATURES) in anchor coordinates; delta: (k,) target time in the
    same units (u); h: time scale in seconds (u = t / h).
    """
    sums = np.asarray(sums, float)
    delta = np.asarray(delta, float)
    k = sums.shape[0]
    m0, m1, m2, m3, m4 = sums[:, :5].T
    d = delta
    dd = d * d
    # moments about the target time (binomial shift of Σ u^k)
    s0 = m0
    s1 = m1 - d * m0
    s2 = m2 - 2 * d * m1 + dd * m0
    s3 = m3 - 3 * d * m2 + 3 * dd * m1 - dd * d * m0
    s4 = m4 - 4 * d * m3 + 6 * dd * m2 - 4 * dd * d * m1 + dd * dd * m0
    yv = sums[:, _Y0:_YY0].reshape(k, N_CHANNELS, 3)
    b0 = yv[:, :, 0]
    b1 = yv[:, :, 1] - d[:, None] * b0
    b2 = yv[:, :, 2] - 2 * d[:, None] * yv[:, :, 1] + dd[:, None] * b0

    # adjugate of G = [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]]
    a00 = s2 * s4 - s3 * s3
    a01 = s2 * s3 - s1 * s4
    a02 = s1 * s3 - s2 * s2
    a11 = s0 * s4 - s2 * s2
    a12 = s1 * s2 - s0 * s3
    a22 = s0 * s2 - s1 * s1
    det = s0 * a00 + s1 * a01 + s2 * a02
    n = np.rint(s0).astype(np.int64)
    scale = s0 * s2 * s4
    with np.errstate(invalid="ignore", divide="ignore"):
        valid = (n >= max(min_samples, 3)) & (scale > 0) & (det > DEGENERATE_DET * scale)
        inv = np.where(valid, 1.0 / np.where(valid, det, 1.0), np.nan)

    # coefficients beta_m of (u - delta)^m, per channel
    beta1 = (a01[:, None] * b0 + a11[:, None] * b1 + a12[:, None] * b2) * inv[:, None]
    beta2 = (a02[:, None] * b0 + a12[:, None] * b1 + a22[:, None] * b2) * inv[:, None]
    beta0 = (a00[:, None] * b0 + a01[:, None] * b1 + a02[:, None] * b2) * inv[:, None]

    # residual sums of squares and cross products: Σ y_i y_j - β_i · b_j
    rss = sums[:, _YY0:] - (
        beta0[:, _PI] * b0[:, _PJ] + beta1[:, _PI] * b1[:, _PJ] + beta2[:, _PI] * b2[:, _PJ]
    )
    dof = n - 3
    with np.errstate(invalid="ignore", divide="ignore"):
        var = rss / np.where(dof > 0, dof, np.nan)[:, None]
    cov_p = np.empty((k, 3, 3))
    cov_q = np.empty((k, 4, 4))
    npos = len(_POS_PAIRS)
    cov_p[:, _POS_IDX[:, 0], _POS_IDX[:, 1]] = var[:, :npos]
    cov_p[:, _POS_IDX[:, 1], _POS_IDX[:, 0]] = var[:, :npos]
    cov_q[:, _QUAT_IDX[:, 0], _QUAT_IDX[:, 1]] = var[:, npos:]
    cov_q[:, _QUAT_IDX[:, 1], _QUAT_IDX[:, 0]] = var[:, npos:]

    h2 = h * h
    return WindowFit(
        n=n,
        valid=valid,
        d1=beta1 / h,
        d2=2.0 * beta2 / h2,
        cov_p=cov_p,
        cov_q=cov_q,
        c11=a11 * inv / h2,
        c22=4.0 * a22 * inv / (h2 * h2),
        c12=2.0 * a12 * inv / (h2 * h),
        c10=a01 * inv / h,
        c20=2.0 * a02 * inv / h2,
    )


def _skew(v: np.ndarray) -> np.ndarray:
    s = np.zeros(v.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -v[..., 2], v[..., 1]
    s[..., 1, 0], s[..., 1, 2] = v[..., 2], -v[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -v[..., 1], v[..., 0]
    return s


def _diag_asbt(a: np.ndarray, s: np.ndarray, b: np.ndarray) -> np.ndarray:
    """diag(A S Bᵀ) for stacks of matrices."""
    return np.einsum("kij,kij->ki", a @ s, b)


def _diag(s: np.ndarray) -> np.ndarray:
    return np.einsum("kii->ki", s)


@dataclass
class BodyState:
    v: np.ndarray
    omega: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    v_world: np.ndarray
    a_world: np.ndarray
    sigma_v: np.ndarray
    sigma_omega: np.ndarray
    sigma_a: np.ndarray
    sigma_alpha: np.ndarray


def body_frame(q_t: np.ndarray, fit: WindowFit) -> BodyState:
    """Algorithm 2, lines 10-16, with first-order propagation of the fit's covariance.

    q_t: (k, 4) unit quaternions at the target times, on the same side of the
    sphere as the window's samples.
    """
    w = q_t[:, 0]
    qv = q_t[:, 1:]
    R = to_matrix(q_t)
    Rt = np.swapaxes(R, 1, 2)
    v_world = fit.d1[:, :3]
    a_world = fit.d2[:, :3]
    qd, qdd = fit.d1[:, 3:], fit.d2[:, 3:]

    # E(q) p = Im(q̄ ⊙ p) = w p_v - p_0 q_v - q_v × p_v
    def im_conj_prod(p: np.ndarray) -> np.ndarray:
        return w[:, None] * p[:, 1:] - p[:, :1] * qv - np.cross(qv, p[:, 1:])

    v = np.einsum("kij,kj->ki", Rt, v_world)
    a_reg = np.einsum("kij,kj->ki", Rt, a_world)
    omega = 2.0 * im_conj_prod(qd)
    alpha = 2.0 * im_conj_prod(qdd)
    a = a_reg - np.cross(omega, v)

    # --- uncertainty -------------------------------------------------------
    # Position noise in the body frame; quaternion noise as a body-frame
    # rotation vector δθ (δq = ½ q ⊙ [0, δθ]), Σθ = 4 E Σq Eᵀ.
    E = np.empty((len(w), 3, 4))
    E[:, :, 0] = -qv
    E[:, :, 1:] = w[:, None, None] * np.eye(3) - _skew(qv)
    s_th = 4.0 * (E @ fit.cov_q @ np.swapaxes(E, 1, 2))
    s_pb = Rt @ fit.cov_p @ R
    z0 = np.einsum("ki,ki->k", q_t, qd)
    z0dd = np.einsum("ki,ki->k", q_t, qdd)
    eye = np.eye(3)
    Vx, Wx = _skew(v), _skew(omega)
    J_om = 0.5 * Wx - z0[:, None, None] * eye  # ∂ω/∂δθ at the target sample
    J_al = 0.5 * _skew(alpha) - z0dd[:, None, None] * eye
    K = _skew(a_reg) + Vx @ J_om - Wx @ Vx  # ∂a/∂δθ
    c11, c22, c12 = fit.c11[:, None], fit.c22[:, None], fit.c12[:, None]
    c10, c20 = fit.c10[:, None], fit.c20[:, None]
    d_pb, d_th = _diag(s_pb), _diag(s_th)

    var_v = d_pb * c11 + _diag_asbt(Vx, s_th, Vx)
    var_om = d_th * c11 + _diag_asbt(J_om, s_th, J_om) + 2 * c10 * _diag(J_om @ s_th)
    var_al = d_th * c22 + _diag_asbt(J_al, s_th, J_al) + 2 * c20 * _diag(J_al @ s_th)
    var_a = (
        d_pb * c22
        + _diag_asbt(Wx, s_pb, Wx) * c11
        - 2 * c12 * _diag(Wx @ s_pb)
        + _diag_asbt(Vx, s_th, Vx) * c11
        + _diag_asbt(K, s_th, K)
        + 2 * c10 * _diag_asbt(Vx, s_th, K)
    )

    def sigma(var: np.ndarray) -> np.ndarray:
        # rounding can make a zero variance slightly negative
        return np.sqrt(np.maximum(var, 0.0))

    bad = ~fit.valid
    out = BodyState(
        v=v,
        omega=omega,
        a=a,
        alpha=alpha,
        v_world=v_world,
        a_world=a_world,
        sigma_v=sigma(var_v),
        sigma_omega=sigma(var_om),
        sigma_a=sigma(var_a),
        sigma_alpha=sigma(var_al),
    )
    if bad.any():
        for arr in vars(out).values():
            arr[bad] = np.nan
    return out
