"""The smoother's motion model: a constant-jerk chain per axis, in a local time scale.

Each axis of position (world frame) and of the body-frame orientation error
is a chain s = [x, x'·T, x''·T², x'''·T³] driven by white snap, observed in
its first state. T is the chain's time scale: with the measurement variance
taken as 1, the snap's spectral density is T⁻⁷, so the gains depend on h/T
alone and never on the data's units or noise level (that scale is estimated
from the innovations instead). In the scaled time u = h/T:

    F(u)ᵢⱼ = u^(j-i) / (j-i)!  (j ≥ i)
    Q(u)ᵢⱼ = u^(7-i-j) / ((3-i)! (3-j)! (7-i-j))      (integrated white snap, N = 4)

The three axes of a chain share one covariance: the noise is taken isotropic
and the orientation's cross-axis coupling (-[ω]×) is left out of the
covariance, so every covariance here is 4×4. Functions work in place on
small arrays, for the compiled kernel.
"""

from __future__ import annotations

import math

from .compiled import hot

N = 4  # states per axis
_FACT = (1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0, 5040.0)
DIFFUSE = 1e6  # prior variance of the derivatives at a segment's start, in units of the measurement's


@hot
def transition(u, f):
    term = 1.0
    for d in range(N):  # the d-th superdiagonal: u^d / d!
        for i in range(N - d):
            f[i, i + d] = term
            f[i + d, i] = 0.0 if d else term
        term *= u / (d + 1)


@hot
def predict_cov(pf, u, f, pp):
    """pp = F pf Fᵀ + Q(u), for f = F(u)."""
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for k in range(i, N):
                for m in range(j, N):
                    acc += f[i, k] * pf[k, m] * f[j, m]
            e = 2 * N - 1 - i - j
            pp[i, j] = acc + u**e / (_FACT[N - 1 - i] * _FACT[N - 1 - j] * e)


@hot
def update_cov(pp, pf, gain):
    """Measurement of state 0 with unit variance: pf and the gain K from the prediction pp; returns S."""
    s = pp[0, 0] + 1.0
    for i in range(N):
        gain[i] = pp[i, 0] / s
    for i in range(N):
        for j in range(N):
            pf[i, j] = pp[i, j] - gain[i] * gain[j] * s
    for i in range(N):  # exact symmetry, so batch and stream round alike
        for j in range(i):
            pf[i, j] = pf[j, i]
    return s


@hot
def noise_step(a, c, gain, tmp):
    """c = a c aᵀ + K Kᵀ in place (the filter's error from unit measurement noise alone, a = F - K F[0])."""
    for i in range(N):
        for k in range(N):
            acc = 0.0
            for m in range(N):
                acc += a[i, m] * c[m, k]
            tmp[i, k] = acc
    for i in range(N):
        for k in range(N):
            acc = gain[i] * gain[k]
            for m in range(N):
                acc += tmp[i, m] * a[k, m]
            c[i, k] = acc


@hot
def start_cov(pf):
    """The posterior after a segment's first measurement under a diffuse prior on the derivatives."""
    for i in range(N):
        for j in range(N):
            pf[i, j] = 0.0
    pf[0, 0] = 1.0
    for i in range(1, N):
        pf[i, i] = DIFFUSE


@hot
def smoother_gain(pf, f, pp, g, work):
    """g = pf Fᵀ pp⁻¹ (Rauch-Tung-Striebel), by a Cholesky solve of pp gᵀ = F pf. work: (N, N)."""
    chol = work
    for i in range(N):
        for j in range(i + 1):
            acc = pp[i, j]
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            if i == j:
                chol[i, i] = math.sqrt(acc) if acc > 0.0 else 1e-300
            else:
                chol[i, j] = acc / chol[j, j]
    for c in range(N):  # column c of gᵀ (row c of g): solve L Lᵀ z = (F pf)[:, c]
        for i in range(N):
            acc = 0.0
            for k in range(i, N):
                acc += f[i, k] * pf[k, c]
            for k in range(i):
                acc -= chol[i, k] * g[c, k]
            g[c, i] = acc / chol[i, i]
        for i in range(N - 1, -1, -1):
            acc = g[c, i]
            for k in range(i + 1, N):
                acc -= chol[k, i] * g[c, k]
            g[c, i] = acc / chol[i, i]


@hot
def quat_exp_right(q, rv, out):
    """out = q ⊙ Exp(rv): q turned by the body-frame rotation vector rv."""
    a = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    w = math.cos(0.5 * a)
    k = 0.5 - a * a / 48.0 if a < 1e-4 else math.sin(0.5 * a) / a
    x, y, z = k * rv[0], k * rv[1], k * rv[2]
    out[0] = q[0] * w - q[1] * x - q[2] * y - q[3] * z
    out[1] = q[0] * x + q[1] * w + q[2] * z - q[3] * y
    out[2] = q[0] * y - q[1] * z + q[2] * w + q[3] * x
    out[3] = q[0] * z + q[1] * y - q[2] * x + q[3] * w
    n = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3])
    for i in range(4):
        out[i] /= n


@hot
def quat_log_between(a, b, rv):
    """rv = Log(ā ⊙ b), the body-frame rotation vector from a to b, whichever sign b has."""
    w = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    x = a[0] * b[1] - a[1] * b[0] - a[2] * b[3] + a[3] * b[2]
    y = a[0] * b[2] + a[1] * b[3] - a[2] * b[0] - a[3] * b[1]
    z = a[0] * b[3] - a[1] * b[2] + a[2] * b[1] - a[3] * b[0]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / w if s < 1e-8 else 2.0 * math.atan2(s, w) / s
    rv[0], rv[1], rv[2] = k * x, k * y, k * z
