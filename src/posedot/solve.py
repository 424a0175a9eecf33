"""A window's solution from its sums (Sittel, Müller & Burgard 2013, Alg. 1-2), with σ.

Algorithm 1 fits x(t) = x0 + ẋ t + ½ ẍ t² on every channel by least squares (the normal
matrix G of the moments Σ u^k about the target time); Algorithm 2 turns the fitted rates into
the body frame (v = Rᵀ ṗ, ω = 2 Im(q̄ ⊙ q̇), α = 2 Im(q̄ ⊙ q̈), a = Rᵀ p̈ − ω × v). σ:
posedot.uncertainty. Layouts: posedot.layout.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .layout import OUT_VALID, OUTPUTS, Y0, YY0
from .uncertainty import propagate_sigma

N_ESTIMATES = 3 * OUTPUTS.index("sigma_v")  # the row's values before its σ (which may be NaN: n = 3 leaves no dof)

#: A window is degenerate when det(G) < DEGENERATE_DET * G00*G11*G22, for the
#: normal matrix G of the fit about the target time. The ratio lies in [0, 1]
#: (Hadamard) and does not change with the time unit or the window length.
DEGENERATE_DET = 1e-8


@njit(cache=True, inline="always")
def _fit_channel(S, c, d, dd, a00, a01, a02, a11, a12, a22, inv):
    """Channel c's right-hand side b about the target time, and its coefficients β = G⁻¹ b."""
    y0 = S[Y0 + 3 * c]
    y1 = S[Y0 + 3 * c + 1]
    y2 = S[Y0 + 3 * c + 2]
    b0 = y0
    b1 = y1 - d * y0
    b2 = y2 - 2 * d * y1 + dd * y0
    return (b0, b1, b2, (a00 * b0 + a01 * b1 + a02 * b2) * inv, (a01 * b0 + a11 * b1 + a12 * b2) * inv,
            (a02 * b0 + a12 * b1 + a22 * b2) * inv)


@njit(cache=True, inline="always")
def _rss(S, k, fi, fj, inv_dof):
    """Per-sample residual covariance of channels i, j: (Σ y_i y_j − β_i · b_j) / (n − 3)."""
    return (S[YY0 + k] - (fi[3] * fj[0] + fi[4] * fj[1] + fi[5] * fj[2])) * inv_dof


@njit(cache=True, inline="always")
def _rotation(q):
    """R(q), body -> world, row-major, of a unit quaternion [w, x, y, z]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True, inline="always")
def _im_conj_mul(q, f3, f4, f5, f6):
    """Im(q̄ ⊙ f) of a quaternion f = [f3, f4, f5, f6]: w f_v − f_0 q_v − q_v × f_v."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (-x * f3 + w * f4 + z * f5 - y * f6, -y * f3 - z * f4 + w * f5 + x * f6, -z * f3 + y * f4 - x * f5 + w * f6)


@njit(cache=True, inline="always")
def _invalid(o):
    for f in range(OUT_VALID):
        o[f] = np.nan
    o[OUT_VALID] = 0.0


@njit(cache=True, error_model="numpy", inline="always")  # inlined: a call's refcounting costs more than the row
def solve_row(S, d, q, h, min_samples, o):
    """One window: sums S (N_FEATURES) in anchor coordinates, target time d in the same units, the
    unit quaternion q at the target (same side of the sphere as its window), h seconds per unit
    of u; writes the row o (N_OUT). Scalars throughout: no stores that could alias S or o."""
    dd = d * d
    m0, m1, m2, m3, m4 = S[0], S[1], S[2], S[3], S[4]
    # moments about the target time (binomial shift of Σ u^k)
    s0 = m0
    s1 = m1 - d * m0
    s2 = m2 - 2 * d * m1 + dd * m0
    s3 = m3 - 3 * d * m2 + 3 * dd * m1 - dd * d * m0
    s4 = m4 - 4 * d * m3 + 6 * dd * m2 - 4 * dd * d * m1 + dd * dd * m0
    # adjugate of G = [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]]
    a00 = s2 * s4 - s3 * s3
    a01 = s2 * s3 - s1 * s4
    a02 = s1 * s3 - s2 * s2
    a11 = s0 * s4 - s2 * s2
    a12 = s1 * s2 - s0 * s3
    a22 = s0 * s2 - s1 * s1
    det = s0 * a00 + s1 * a01 + s2 * a02
    n = int(round(s0))
    scale = s0 * s2 * s4
    if n < max(min_samples, 3) or not (scale > 0) or not (det > DEGENERATE_DET * scale):
        _invalid(o)
        return
    inv = 1.0 / det
    f0 = _fit_channel(S, 0, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f1 = _fit_channel(S, 1, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f2 = _fit_channel(S, 2, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f3 = _fit_channel(S, 3, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f4 = _fit_channel(S, 4, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f5 = _fit_channel(S, 5, d, dd, a00, a01, a02, a11, a12, a22, inv)
    f6 = _fit_channel(S, 6, d, dd, a00, a01, a02, a11, a12, a22, inv)
    inv_dof = 1.0 / (n - 3) if n > 3 else np.nan
    cov_p = (_rss(S, 0, f0, f0, inv_dof), _rss(S, 1, f0, f1, inv_dof), _rss(S, 2, f0, f2, inv_dof),
             _rss(S, 3, f1, f1, inv_dof), _rss(S, 4, f1, f2, inv_dof), _rss(S, 5, f2, f2, inv_dof))
    cov_q = (_rss(S, 6, f3, f3, inv_dof), _rss(S, 7, f3, f4, inv_dof), _rss(S, 8, f3, f5, inv_dof),
             _rss(S, 9, f3, f6, inv_dof), _rss(S, 10, f4, f4, inv_dof), _rss(S, 11, f4, f5, inv_dof),
             _rss(S, 12, f4, f6, inv_dof), _rss(S, 13, f5, f5, inv_dof), _rss(S, 14, f5, f6, inv_dof),
             _rss(S, 15, f6, f6, inv_dof))
    ih = 1.0 / h
    ih2 = ih * ih
    R = _rotation(q)
    # β[1] and β[2] are the rates per unit of u; ẋ = β1/h, ẍ = 2 β2/h²
    vw = (f0[4] * ih, f1[4] * ih, f2[4] * ih)
    aw = (2.0 * f0[5] * ih2, 2.0 * f1[5] * ih2, 2.0 * f2[5] * ih2)
    v = (R[0] * vw[0] + R[3] * vw[1] + R[6] * vw[2], R[1] * vw[0] + R[4] * vw[1] + R[7] * vw[2],
         R[2] * vw[0] + R[5] * vw[1] + R[8] * vw[2])
    a_reg = (R[0] * aw[0] + R[3] * aw[1] + R[6] * aw[2], R[1] * aw[0] + R[4] * aw[1] + R[7] * aw[2],
             R[2] * aw[0] + R[5] * aw[1] + R[8] * aw[2])
    e1 = _im_conj_mul(q, f3[4], f4[4], f5[4], f6[4])
    e2 = _im_conj_mul(q, f3[5], f4[5], f5[5], f6[5])
    om = (2.0 * ih * e1[0], 2.0 * ih * e1[1], 2.0 * ih * e1[2])
    al = (4.0 * ih2 * e2[0], 4.0 * ih2 * e2[1], 4.0 * ih2 * e2[2])
    z0 = (q[0] * f3[4] + q[1] * f4[4] + q[2] * f5[4] + q[3] * f6[4]) * ih
    z0dd = (q[0] * f3[5] + q[1] * f4[5] + q[2] * f5[5] + q[3] * f6[5]) * 2.0 * ih2
    for i in range(3):
        o[i] = v[i]
        o[3 + i] = om[i]
        o[9 + i] = al[i]
        o[12 + i] = vw[i]
        o[15 + i] = aw[i]
    # a <- a - ω × v
    o[6] = a_reg[0] - (om[1] * v[2] - om[2] * v[1])
    o[7] = a_reg[1] - (om[2] * v[0] - om[0] * v[2])
    o[8] = a_reg[2] - (om[0] * v[1] - om[1] * v[0])
    for f in range(N_ESTIMATES):  # overflowed sums (a pose of 1e308 in the window): invalid, never NaN with valid
        if not math.isfinite(o[f]):
            _invalid(o)
            return
    c11 = a11 * inv * ih2
    c22 = 4.0 * a22 * inv * ih2 * ih2
    c12 = 2.0 * a12 * inv * ih2 * ih
    c10 = a01 * inv * ih
    c20 = 2.0 * a02 * inv * ih2
    propagate_sigma(o, R, q, cov_p, cov_q, v, om, al, a_reg, z0, z0dd, c11, c22, c12, c10, c20)
    o[OUT_VALID] = 1.0


@njit(cache=True, _nrt=False, error_model="numpy")  # posedot.compiled.hot, with numpy's error model
def solve_windows(sums, delta, q_t, h, min_samples, out):
    """solve_row on every row: sums (k, N_FEATURES), delta (k,), q_t (k, 4); writes out (k, N_OUT)."""
    for r in range(sums.shape[0]):
        solve_row(sums[r], delta[r], q_t[r], h, min_samples, out[r])


@njit(cache=True, parallel=True)
def solve_windows_parallel(sums, delta, q_t, h, min_samples, out, chunks):
    """solve_windows on chunks of rows in parallel (the same arithmetic per row, so the same results)."""
    k_n = sums.shape[0]
    chunks = max(1, min(k_n, chunks))
    for c in prange(chunks):
        a = c * k_n // chunks
        b = (c + 1) * k_n // chunks
        solve_windows(sums[a:b], delta[a:b], q_t[a:b], h, min_samples, out[a:b])
