"""Windowed constant-acceleration regression (Sittel, Müller & Burgard 2013, Alg. 1-2).

Compiled (numba) kernels on numpy arrays, shared by the batch and the
streaming estimators; no I/O. A window is summarised by a vector of
``N_FEATURES`` sums over its samples, taken in a local frame: times
``u = (t - anchor) / h`` and values ``y = x - x_anchor`` on the 7 pose
channels (px, py, pz, qw, qx, qy, qz). The sums are additive, so a window is
a difference of prefix sums and a sliding window is an add/remove update.
Keeping anchor and scale local keeps every sum O(1) in magnitude, whatever
the epoch of the timestamps.

Layout of a feature vector:

- ``[0:5]``   Σ u^k, k = 0..4
- ``[5:26]``  Σ y_c u^m, channel-major (c = 0..6, m = 0..2)
- ``[26:32]`` Σ y_i y_j over position pairs (residual covariance)
- ``[32:42]`` Σ y_i y_j over quaternion pairs

Layout of a solved row (``OUT_*`` slices): v, omega, a, alpha (body frame),
v_world, a_world, then sigma of v, omega, a, alpha, then valid (1.0 / 0.0).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .uncertainty import propagate_sigma

N_CHANNELS = 7
_PAIRS = [(i, j) for i in range(3) for j in range(i, 3)] + [(i, j) for i in range(3, 7) for j in range(i, 7)]
PAIR_I = np.array([i for i, _ in _PAIRS], dtype=np.int64)
PAIR_J = np.array([j for _, j in _PAIRS], dtype=np.int64)
_Y0 = 5
_YY0 = _Y0 + 3 * N_CHANNELS
N_PAIRS = len(_PAIRS)
N_FEATURES = _YY0 + N_PAIRS

OUTPUTS = ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")
OUT_VALID = 3 * len(OUTPUTS)
N_OUT = OUT_VALID + 1

#: A window is degenerate when det(G) < DEGENERATE_DET * G00*G11*G22, for the
#: normal matrix G of the fit about the target time. The ratio lies in [0, 1]
#: (Hadamard) and does not change with the time unit or the window length.
DEGENERATE_DET = 1e-8


@njit(cache=True)
def add_features(u, y, w, out):
    """out += w * features of one sample (local time u, local values y[7])."""
    u2 = u * u
    out[0] += w
    out[1] += w * u
    out[2] += w * u2
    out[3] += w * u2 * u
    out[4] += w * u2 * u2
    for c in range(N_CHANNELS):
        yc = w * y[c]
        out[_Y0 + 3 * c] += yc
        out[_Y0 + 3 * c + 1] += yc * u
        out[_Y0 + 3 * c + 2] += yc * u2
    for k in range(N_PAIRS):
        out[_YY0 + k] += w * y[PAIR_I[k]] * y[PAIR_J[k]]


@njit(cache=True)
def prefix_sums(keys, unit, x, start, stop, t_anchor, x_anchor, inv_h, pre):
    """pre[k] = pre[0] + Σ features of samples start .. start+k-1, about (t_anchor, x_anchor).

    keys: timestamps (int64 ns or float s), unit: seconds per key unit. The
    difference keys[j] - t_anchor is taken in the keys' own type (exact).
    """
    y = np.empty(N_CHANNELS)
    for j in range(start, stop):
        k = j - start
        for f in range(N_FEATURES):
            pre[k + 1, f] = pre[k, f]
        for c in range(N_CHANNELS):
            y[c] = x[j, c] - x_anchor[c]
        add_features((keys[j] - t_anchor) * unit * inv_h, y, 1.0, pre[k + 1])


@njit(cache=True)
def direct_sums(keys, unit, x, lo, hi, i, inv_h, out):
    """Sums of window [lo, hi) about its own target i.

    For windows much narrower than nominal (segment ends, sparse data), where
    shifting sums from a distant anchor would cancel digits.
    """
    y = np.empty(N_CHANNELS)
    for f in range(N_FEATURES):
        out[f] = 0.0
    for j in range(lo, hi):
        for c in range(N_CHANNELS):
            y[c] = x[j, c] - x[i, c]
        add_features((keys[j] - keys[i]) * unit * inv_h, y, 1.0, out)


#: Narrow windows of at most this many samples are summed directly (O(samples) each). A wider
#: one (a window far longer than the data: a huge query window) takes the prefix sums, whose
#: anchor is then within the window anyway, so the re-estimate of n poses stays O(n).
DIRECT_MAX = 64


@njit(cache=True)
def is_narrow(keys, unit, lo, hi, h, narrow_n):
    """A window spanning less than half the nominal one: h = window / 2 seconds, or fewer
    than narrow_n samples for a sample window (narrow_n > 0); and of at most DIRECT_MAX samples."""
    if hi - lo > DIRECT_MAX:
        return False
    if narrow_n > 0:
        return hi - lo < narrow_n
    return (keys[hi - 1] - keys[lo]) * unit < h


@njit(cache=True, error_model="numpy")
def _estimate_block_range(keys, unit, x, lo, hi, b_start, b_end, b0, b1, h, narrow_n, min_samples, out):
    inv_h = 1.0 / h
    width = 0
    per = 0
    for b in range(b0, b1):
        width = max(width, hi[b_end[b] - 1] - lo[b_start[b]])
        per = max(per, b_end[b] - b_start[b])
    pre = np.empty((width + 1, N_FEATURES))
    sums = np.empty((per, N_FEATURES))
    delta = np.empty(per)
    for b in range(b0, b1):
        i0, i1 = b_start[b], b_end[b]
        base = lo[i0]
        anchor = (i0 + i1 - 1) // 2
        pre[0] = 0.0
        prefix_sums(keys, unit, x, base, hi[i1 - 1], keys[anchor], x[anchor], inv_h, pre)
        for i in range(i0, i1):
            r = i - i0
            if is_narrow(keys, unit, lo[i], hi[i], h, narrow_n):
                direct_sums(keys, unit, x, lo[i], hi[i], i, inv_h, sums[r])
                delta[r] = 0.0
            else:
                for f in range(N_FEATURES):
                    sums[r, f] = pre[hi[i] - base, f] - pre[lo[i] - base, f]
                delta[r] = (keys[i] - keys[anchor]) * unit * inv_h
        solve_windows(sums[: i1 - i0], delta[: i1 - i0], x[i0:i1, 3:], h, min_samples, out[i0:i1])


@njit(cache=True, parallel=True)
def estimate_blocks(keys, unit, x, lo, hi, b_start, b_end, h, narrow_n, min_samples, out, chunks):
    """Solve every target of every block; out: (n, N_OUT). Chunks of blocks run in parallel.

    A block's targets share an anchor (its middle sample); its windows are
    differences of prefix sums over the samples they touch, in that frame.
    """
    nb = len(b_start)
    chunks = max(1, min(nb, chunks))
    for c in prange(chunks):
        _estimate_block_range(keys, unit, x, lo, hi, b_start, b_end, c * nb // chunks, (c + 1) * nb // chunks, h, narrow_n, min_samples, out)


@njit(cache=True, inline="always")
def residual_covariance(S, beta, b, n, cov_p, cov_q):
    """Per-sample covariance of the position (cov_p) and quaternion (cov_q) channels from the fit's residuals."""
    # residual covariance per sample: (Σ y_i y_j - β_i · b_j) / (n - 3)
    inv_dof = 1.0 / (n - 3) if n > 3 else np.nan
    for p in range(N_PAIRS):
        i, j = PAIR_I[p], PAIR_J[p]
        rss = S[_YY0 + p] - (beta[0, i] * b[0, j] + beta[1, i] * b[1, j] + beta[2, i] * b[2, j])
        var = rss * inv_dof
        if i < 3:
            cov_p[i, j] = var
            cov_p[j, i] = var
        else:
            cov_q[i - 3, j - 3] = var
            cov_q[j - 3, i - 3] = var


@njit(cache=True, inline="always")
def rotations(q, R, E):
    """R(q), body -> world, and E(q), the rows of Im(q̄ ⊙ ·), of a unit quaternion [w, x, y, z]."""
    w, qx, qy, qz = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    R[0, 1] = 2 * (qx * qy - w * qz)
    R[0, 2] = 2 * (qx * qz + w * qy)
    R[1, 0] = 2 * (qx * qy + w * qz)
    R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    R[1, 2] = 2 * (qy * qz - w * qx)
    R[2, 0] = 2 * (qx * qz - w * qy)
    R[2, 1] = 2 * (qy * qz + w * qx)
    R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    # E(q) p = Im(q̄ ⊙ p) = w p_v - p_0 q_v - q_v × p_v
    E[0, 0], E[0, 1], E[0, 2], E[0, 3] = -qx, w, qz, -qy
    E[1, 0], E[1, 1], E[1, 2], E[1, 3] = -qy, -qz, w, qx
    E[2, 0], E[2, 1], E[2, 2], E[2, 3] = -qz, qy, -qx, w


@njit(cache=True, error_model="numpy")
def solve_windows(sums, delta, q_t, h, min_samples, out):
    """Algorithm 1 on every channel, then Algorithm 2 (body frame, fictitious force), with σ.

    sums: (k, N_FEATURES) window sums in anchor coordinates; delta: (k,)
    target time in the same units; q_t: (k, 4) unit quaternion at each target
    (same side of the sphere as its window); h: seconds per unit of u.
    Writes (k, N_OUT) rows to out.

    σ: the residuals give the per-sample covariance of the position channels
    (Σp) and of the quaternion channels (Σq); Cov(coefficients) = Σ ⊗ G⁻¹.
    Quaternion noise enters as a body-frame rotation vector δθ
    (δq = ½ q ⊙ [0, δθ], Σθ = 4 E Σq Eᵀ), both through the fitted rates and
    through the measured q_t used to rotate them; first-order propagation.
    """
    k_n = sums.shape[0]
    beta = np.empty((3, N_CHANNELS))
    b = np.empty((3, N_CHANNELS))
    cov_p = np.empty((3, 3))
    cov_q = np.empty((4, 4))
    R = np.empty((3, 3))
    E = np.empty((3, 4))
    work = (np.empty((3, 4)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
            np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)))  # scratch of propagate_sigma
    v = np.empty(3)
    om = np.empty(3)
    al = np.empty(3)
    a_reg = np.empty(3)
    ih = 1.0 / h
    ih2 = ih * ih
    for r in range(k_n):
        S = sums[r]
        d = delta[r]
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
        o = out[r]
        if n < max(min_samples, 3) or not (scale > 0) or not (det > DEGENERATE_DET * scale):
            for f in range(OUT_VALID):
                o[f] = np.nan
            o[OUT_VALID] = 0.0
            continue
        inv = 1.0 / det
        for c in range(N_CHANNELS):
            y0 = S[_Y0 + 3 * c]
            y1 = S[_Y0 + 3 * c + 1]
            y2 = S[_Y0 + 3 * c + 2]
            b[0, c] = y0
            b[1, c] = y1 - d * y0
            b[2, c] = y2 - 2 * d * y1 + dd * y0
            beta[0, c] = (a00 * b[0, c] + a01 * b[1, c] + a02 * b[2, c]) * inv
            beta[1, c] = (a01 * b[0, c] + a11 * b[1, c] + a12 * b[2, c]) * inv
            beta[2, c] = (a02 * b[0, c] + a12 * b[1, c] + a22 * b[2, c]) * inv
        residual_covariance(S, beta, b, n, cov_p, cov_q)
        c11 = a11 * inv * ih2
        c22 = 4.0 * a22 * inv * ih2 * ih2
        c12 = 2.0 * a12 * inv * ih2 * ih
        c10 = a01 * inv * ih
        c20 = 2.0 * a02 * inv * ih2

        rotations(q_t[r], R, E)
        z0 = 0.0
        z0dd = 0.0
        for i in range(4):
            z0 += q_t[r, i] * beta[1, 3 + i]
            z0dd += q_t[r, i] * beta[2, 3 + i]
        z0 *= ih
        z0dd *= 2.0 * ih2
        for i in range(3):
            vi = 0.0
            ai = 0.0
            oi = 0.0
            li = 0.0
            for j in range(3):
                vi += R[j, i] * beta[1, j]
                ai += R[j, i] * beta[2, j]
            for j in range(4):
                oi += E[i, j] * beta[1, 3 + j]
                li += E[i, j] * beta[2, 3 + j]
            v[i] = vi * ih
            a_reg[i] = 2.0 * ai * ih2
            om[i] = 2.0 * oi * ih
            al[i] = 4.0 * li * ih2
            o[12 + i] = beta[1, i] * ih
            o[15 + i] = 2.0 * beta[2, i] * ih2
        for i in range(3):
            o[i] = v[i]
            o[3 + i] = om[i]
            o[9 + i] = al[i]
        # a <- a - ω × v
        o[6] = a_reg[0] - (om[1] * v[2] - om[2] * v[1])
        o[7] = a_reg[1] - (om[2] * v[0] - om[0] * v[2])
        o[8] = a_reg[2] - (om[0] * v[1] - om[1] * v[0])

        propagate_sigma(o, R, E, cov_p, cov_q, v, om, al, a_reg, z0, z0dd, c11, c22, c12, c10, c20, work)
        o[OUT_VALID] = 1.0


@njit(cache=True, parallel=True)
def solve_windows_parallel(sums, delta, q_t, h, min_samples, out, chunks):
    """solve_windows on chunks of rows in parallel (the same arithmetic per row, so the same results)."""
    k_n = sums.shape[0]
    chunks = max(1, min(k_n, chunks))
    for c in prange(chunks):
        a = c * k_n // chunks
        b = (c + 1) * k_n // chunks
        solve_windows(sums[a:b], delta[a:b], q_t[a:b], h, min_samples, out[a:b])
