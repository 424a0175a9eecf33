"""σ of the body-frame estimates: first-order propagation of the window's residual covariances.

The residuals give the per-sample covariance of the position channels (Σp) and of the
quaternion channels (Σq); Cov(coefficients) = Σ ⊗ G⁻¹, whose entries arrive here as c11
(velocity), c22 (acceleration) and the cross terms c12, c10, c20. Quaternion noise enters as a
body-frame rotation vector δθ (δq = ½ q ⊙ [0, δθ], Σθ = 4 E Σq Eᵀ), both through the fitted
rates and through the measured q_t used to rotate them. With Σb = Rᵀ Σp R, V = [v]×, W = [ω]×:

- var v = diag(Σb) c11 + diag(V Σθ Vᵀ)
- var ω = diag(Σθ) c11 + diag(J Σθ Jᵀ) + 2 c10 diag(J Σθ),        J = ½ W − z0 I
- var α = diag(Σθ) c22 + diag(J' Σθ J'ᵀ) + 2 c20 diag(J' Σθ),     J' = ½ [α]× − z0'' I
- var a = diag(Σb) c22 + diag(W Σb Wᵀ) c11 − 2 c12 diag(W Σb) + diag(V Σθ Vᵀ) c11
          + diag(K Σθ Kᵀ) + 2 c10 diag(V Σθ Kᵀ),                    K = ∂a/∂δθ = [a_reg]× + V J − W V

Every term is written out in scalars (skew forms in closed form, K = [a_reg − z0 v]× + ½ ω vᵀ
− v ωᵀ + ½ (v·ω) I from [v]×[ω]× = ω vᵀ − (v·ω) I): no scratch matrices, a few hundred flops
(tests/test_uncertainty.py checks it against the matrix form above).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


# The scalar helpers are plain compiled calls, which LLVM inlines (no arrays, so no reference counting):
# numba's own inlining of them made the solve's cold compile half as long again.
@njit(cache=True)
def _sigma(var):
    if var != var:  # no residual degrees of freedom
        return np.nan
    return math.sqrt(var) if var > 0 else 0.0  # rounding can make a zero variance negative


@njit(cache=True)
def _skew_quad(u0, u1, u2, s00, s01, s02, s11, s12, s22):
    """diag([u]× S [u]×ᵀ) and diag([u]× S) of a symmetric S."""
    q0 = u2 * u2 * s11 - 2.0 * u1 * u2 * s12 + u1 * u1 * s22
    q1 = u2 * u2 * s00 - 2.0 * u0 * u2 * s02 + u0 * u0 * s22
    q2 = u1 * u1 * s00 - 2.0 * u0 * u1 * s01 + u0 * u0 * s11
    l0 = u1 * s02 - u2 * s01
    l1 = u2 * s01 - u0 * s12
    l2 = u0 * s12 - u1 * s02
    return q0, q1, q2, l0, l1, l2


@njit(cache=True)
def _row_quad(k0, k1, k2, s00, s01, s02, s11, s12, s22):
    """k S kᵀ of a row k and a symmetric S."""
    return (k0 * k0 * s00 + k1 * k1 * s11 + k2 * k2 * s22
            + 2.0 * (k0 * k1 * s01 + k0 * k2 * s02 + k1 * k2 * s12))


@njit(cache=True)
def _row_form(r0, r1, r2, k0, k1, k2, s00, s01, s02, s11, s12, s22):
    """r S kᵀ of rows r, k and a symmetric S."""
    return (r0 * (s00 * k0 + s01 * k1 + s02 * k2) + r1 * (s01 * k0 + s11 * k1 + s12 * k2)
            + r2 * (s02 * k0 + s12 * k1 + s22 * k2))


@njit(cache=True)
def _sym4_apply(c, e):
    """C e of a symmetric 4×4 C (its 10 entries 00, 01, 02, 03, 11, 12, 13, 22, 23, 33) and a 4-vector e."""
    return (c[0] * e[0] + c[1] * e[1] + c[2] * e[2] + c[3] * e[3],
            c[1] * e[0] + c[4] * e[1] + c[5] * e[2] + c[6] * e[3],
            c[2] * e[0] + c[5] * e[1] + c[7] * e[2] + c[8] * e[3],
            c[3] * e[0] + c[6] * e[1] + c[8] * e[2] + c[9] * e[3])


@njit(cache=True)
def _dot4(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


@njit(cache=True)
def _theta_cov(q, cq):
    """Σθ = 4 E Σq Eᵀ, the 6 entries (00, 01, 02, 11, 12, 22) of a symmetric 3×3."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    e0, e1, e2 = (-x, w, z, -y), (-y, -z, w, x), (-z, y, -x, w)  # the rows of E(q): Im(q̄ ⊙ ·)
    t0, t1, t2 = _sym4_apply(cq, e0), _sym4_apply(cq, e1), _sym4_apply(cq, e2)
    return (4.0 * _dot4(e0, t0), 4.0 * _dot4(e1, t0), 4.0 * _dot4(e2, t0), 4.0 * _dot4(e1, t1),
            4.0 * _dot4(e2, t1), 4.0 * _dot4(e2, t2))


@njit(cache=True)
def _body_cov(R, c):
    """Σb = Rᵀ Σp R of a row-major R and a symmetric Σp (00, 01, 02, 11, 12, 22): its 6 entries."""
    # columns of Σp R
    m0 = (c[0] * R[0] + c[1] * R[3] + c[2] * R[6], c[1] * R[0] + c[3] * R[3] + c[4] * R[6], c[2] * R[0] + c[4] * R[3] + c[5] * R[6])
    m1 = (c[0] * R[1] + c[1] * R[4] + c[2] * R[7], c[1] * R[1] + c[3] * R[4] + c[4] * R[7], c[2] * R[1] + c[4] * R[4] + c[5] * R[7])
    m2 = (c[0] * R[2] + c[1] * R[5] + c[2] * R[8], c[1] * R[2] + c[3] * R[5] + c[4] * R[8], c[2] * R[2] + c[4] * R[5] + c[5] * R[8])
    return (R[0] * m0[0] + R[3] * m0[1] + R[6] * m0[2], R[0] * m1[0] + R[3] * m1[1] + R[6] * m1[2],
            R[0] * m2[0] + R[3] * m2[1] + R[6] * m2[2], R[1] * m1[0] + R[4] * m1[1] + R[7] * m1[2],
            R[1] * m2[0] + R[4] * m2[1] + R[7] * m2[2], R[2] * m2[0] + R[5] * m2[1] + R[8] * m2[2])


@njit(cache=True, inline="always")
def propagate_sigma(o, R, q, cov_p, cov_q, v, om, al, a_reg, z0, z0dd, c11, c22, c12, c10, c20):
    """σ of v, ω, a, α into o[18:30] (see the module's docstring). R: R(q) row-major (9), q: the target's
    unit quaternion, cov_p (6) and cov_q (10): the residual covariances' upper triangles, row by row;
    v, om, al, a_reg: 3-tuples."""
    t00, t01, t02, t11, t12, t22 = _theta_cov(q, cov_q)
    b00, b01, b02, b11, b12, b22 = _body_cov(R, cov_p)
    th_d = (t00, t11, t22)
    pb_d = (b00, b11, b22)
    vq0, vq1, vq2, vl0, vl1, vl2 = _skew_quad(v[0], v[1], v[2], t00, t01, t02, t11, t12, t22)
    wq0, wq1, wq2, wl0, wl1, wl2 = _skew_quad(om[0], om[1], om[2], t00, t01, t02, t11, t12, t22)
    aq0, aq1, aq2, al0, al1, al2 = _skew_quad(al[0], al[1], al[2], t00, t01, t02, t11, t12, t22)
    pq0, pq1, pq2, pl0, pl1, pl2 = _skew_quad(om[0], om[1], om[2], b00, b01, b02, b11, b12, b22)
    vq, wq, wl, aq, alq, pq, pl = (vq0, vq1, vq2), (wq0, wq1, wq2), (wl0, wl1, wl2), (aq0, aq1, aq2), (al0, al1, al2), \
        (pq0, pq1, pq2), (pl0, pl1, pl2)
    # K = [g]× + ½ ω vᵀ − v ωᵀ + ½ (v·ω) I, with g = a_reg − z0 v
    g0, g1, g2 = a_reg[0] - z0 * v[0], a_reg[1] - z0 * v[1], a_reg[2] - z0 * v[2]
    half_vw = 0.5 * (v[0] * om[0] + v[1] * om[1] + v[2] * om[2])
    skew_g = ((0.0, -g2, g1), (g2, 0.0, -g0), (-g1, g0, 0.0))
    skew_v = ((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0))
    for i in range(3):
        k0 = skew_g[i][0] + 0.5 * om[i] * v[0] - v[i] * om[0]
        k1 = skew_g[i][1] + 0.5 * om[i] * v[1] - v[i] * om[1]
        k2 = skew_g[i][2] + 0.5 * om[i] * v[2] - v[i] * om[2]
        if i == 0:
            k0 += half_vw
        elif i == 1:
            k1 += half_vw
        else:
            k2 += half_vw
        r = skew_v[i]
        kk = _row_quad(k0, k1, k2, t00, t01, t02, t11, t12, t22)
        vk = _row_form(r[0], r[1], r[2], k0, k1, k2, t00, t01, t02, t11, t12, t22)
        var_v = pb_d[i] * c11 + vq[i]
        j_om = 0.25 * wq[i] - z0 * wl[i] + z0 * z0 * th_d[i]  # diag(J Σθ Jᵀ)
        var_om = th_d[i] * c11 + j_om + 2.0 * c10 * (0.5 * wl[i] - z0 * th_d[i])
        j_al = 0.25 * aq[i] - z0dd * alq[i] + z0dd * z0dd * th_d[i]
        var_al = th_d[i] * c22 + j_al + 2.0 * c20 * (0.5 * alq[i] - z0dd * th_d[i])
        var_a = pb_d[i] * c22 + pq[i] * c11 - 2.0 * c12 * pl[i] + vq[i] * c11 + kk + 2.0 * c10 * vk
        o[18 + i] = _sigma(var_v)
        o[21 + i] = _sigma(var_om)
        o[24 + i] = _sigma(var_a)
        o[27 + i] = _sigma(var_al)
