"""σ of the body-frame estimates: first-order propagation of the window's residual covariances.

The residuals give the per-sample covariance of the position channels (Σp) and of the
quaternion channels (Σq); Cov(coefficients) = Σ ⊗ G⁻¹, whose entries arrive here as c11
(velocity), c22 (acceleration) and the cross terms c12, c10, c20. Quaternion noise enters as a
body-frame rotation vector δθ (δq = ½ q ⊙ [0, δθ], Σθ = 4 E Σq Eᵀ), both through the fitted
rates and through the measured q_t used to rotate them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _skew(v, s):
    s[0, 0] = 0.0
    s[0, 1] = -v[2]
    s[0, 2] = v[1]
    s[1, 0] = v[2]
    s[1, 1] = 0.0
    s[1, 2] = -v[0]
    s[2, 0] = -v[1]
    s[2, 1] = v[0]
    s[2, 2] = 0.0


@njit(cache=True)
def _mul(a, b, out):
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit(cache=True)
def _diag_asbt(a, s, b, i):
    """(A S Bᵀ)[i, i]."""
    acc = 0.0
    for j in range(a.shape[1]):
        for k in range(b.shape[1]):
            acc += a[i, j] * s[j, k] * b[i, k]
    return acc


@njit(cache=True)
def _diag_as(a, s, i):
    """(A S)[i, i]."""
    acc = 0.0
    for j in range(a.shape[1]):
        acc += a[i, j] * s[j, i]
    return acc


@njit(cache=True)
def _sigma(var):
    if var != var:  # no residual degrees of freedom
        return np.nan
    return math.sqrt(var) if var > 0 else 0.0  # rounding can make a zero variance negative


@njit(cache=True, inline="always")
def propagate_sigma(o, R, E, cov_p, cov_q, v, om, al, a_reg, z0, z0dd, c11, c22, c12, c10, c20, work):
    """σ of v, ω, a, α into o[18:30] (see the module's docstring); work: nine 3×3/3×4 scratch arrays."""
    tmp34, tmp33, s_th, s_pb, Vx, Wx, J_om, J_al, K = work
    _mul(E, cov_q, tmp34)
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(4):
                acc += tmp34[i, m] * E[j, m]
            s_th[i, j] = 4.0 * acc
    _mul(cov_p, R, tmp33)  # s_pb = Rᵀ Σp R
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += R[m, i] * tmp33[m, j]
            s_pb[i, j] = acc
    _skew(v, Vx)
    _skew(om, Wx)
    _skew(al, J_al)
    for i in range(3):
        for j in range(3):
            J_om[i, j] = 0.5 * Wx[i, j]
            J_al[i, j] *= 0.5
        J_om[i, i] -= z0
        J_al[i, i] -= z0dd
    _skew(a_reg, K)  # K = ∂a/∂δθ = [a_reg]× + Vx J_om - Wx Vx
    _mul(Vx, J_om, tmp33)
    for i in range(3):
        for j in range(3):
            K[i, j] += tmp33[i, j]
    _mul(Wx, Vx, tmp33)
    for i in range(3):
        for j in range(3):
            K[i, j] -= tmp33[i, j]
    for i in range(3):
        vx_th_vx = _diag_asbt(Vx, s_th, Vx, i)
        var_v = s_pb[i, i] * c11 + vx_th_vx
        var_om = s_th[i, i] * c11 + _diag_asbt(J_om, s_th, J_om, i) + 2 * c10 * _diag_as(J_om, s_th, i)
        var_al = s_th[i, i] * c22 + _diag_asbt(J_al, s_th, J_al, i) + 2 * c20 * _diag_as(J_al, s_th, i)
        var_a = (
            s_pb[i, i] * c22
            + _diag_asbt(Wx, s_pb, Wx, i) * c11
            - 2 * c12 * _diag_as(Wx, s_pb, i)
            + vx_th_vx * c11
            + _diag_asbt(K, s_th, K, i)
            + 2 * c10 * _diag_asbt(Vx, s_th, K, i)
        )
        o[18 + i] = _sigma(var_v)
        o[21 + i] = _sigma(var_om)
        o[24 + i] = _sigma(var_a)
        o[27 + i] = _sigma(var_al)
