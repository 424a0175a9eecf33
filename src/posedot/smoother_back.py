"""The smoother's backward pass over the lag (RTS) and the estimate it gives, in the regression kernel's row layout.

e = x_smoothed - x_filtered; e_m = 0 at the newest sample m used, and
e_{j-1} = G_{j-1} (K_j ν_j + e_j). With frozen gains (smoother_kernel)
e_k = Σᵢ cᵢ ν_{k+i}, cᵢ = Gⁱ K, tabled once per freeze, and summed as a
queue of two stacks: O(1) a pose however many samples the lag holds. σ is the error
that white measurement noise alone leaves (as the window method's σ is),
not the model's posterior P_s, which also counts the process noise that
smooth motion does not have (and came out 1.2-1.5× the errors' spread).
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import copy_into, hot
from .regression import OUT_VALID
from .smoother_kernel import (
    C_C,
    C_EPOCH,
    C_POW,
    C_VAR,
    CF,
    DO,
    DP,
    GP,
    HH,
    I_C_LEN,
    I_EPOCH,
    I_NEWER,
    I_SEG,
    I_SPLIT,
    I_STEADY,
    I_SUFFIX,
    I_SUM_EPOCH,
    KG,
    LAM,
    NN,
    NU,
    OF,
    PF,
    QF,
    S_B,
    S_G,
    S_K,
    S_VAR,
    SF,
)
from .smoother_model import N, quat_exp_right, transition


@hot
def _back_full(b, k, m, ring, work):
    cap = ring.shape[1]
    w = work[12]
    for chain in range(2):
        e = work[10 + chain]
        e[:] = 0.0
        dcol, g = (DP, GP) if chain == 0 else (DO, GP + NN)
        for j in range(m, k, -1):
            rj, rg = j % cap, (j - 1) % cap
            for i in range(N):
                for a in range(3):
                    w[i, a] = ring[b, rj, dcol + 3 * i + a] + e[i, a]
            for i in range(N):
                for a in range(3):
                    acc = 0.0
                    for c in range(N):
                        acc += ring[b, rg, g + N * i + c] * w[c, a]
                    e[i, a] = acc


@hot
def _extend_tables(b, upto, slot_f, slot_i, ctab):
    """ctab rows up to upto: c_i = G^i K and G^i of the frozen gains, both chains."""
    for i in range(slot_i[b, I_C_LEN] + 1, upto + 1):
        for chain in range(2):
            g, pw = S_G + NN * chain, C_POW + NN * chain
            for r in range(N):
                acc = 0.0
                for c in range(N):
                    prev = slot_f[b, S_K + N * chain + c] if i == 1 else ctab[b, i - 1, C_C + N * chain + c]
                    acc += slot_f[b, g + N * r + c] * prev
                    if i == 1:
                        ctab[b, 1, pw + N * r + c] = slot_f[b, g + N * r + c]
                    else:
                        acc_p = 0.0
                        for d in range(N):
                            acc_p += slot_f[b, g + N * r + d] * ctab[b, i - 1, pw + N * d + c]
                        ctab[b, i, pw + N * r + c] = acc_p
                ctab[b, i, C_C + N * chain + r] = acc
        slot_i[b, I_C_LEN] = i


@hot
def _split(b, k, m, ring, slot_f, slot_i, ctab):
    """Suffix sums S_j = Σ_{i=j..m} G^(i-j+1) K ν_i for j = m down to k + 1, by S_j = c_1 ν_j + G S_{j+1}
    (stored at row j); the newer sum starts empty after m."""
    cap = ring.shape[1]
    _extend_tables(b, 1, slot_f, slot_i, ctab)
    for j in range(m, k, -1):
        rj, rn = j % cap, (j + 1) % cap
        for chain in range(2):
            g, col = S_G + NN * chain, SF + 3 * N * chain
            for r in range(N):
                c1 = ctab[b, 1, C_C + N * chain + r]
                for a in range(3):
                    acc = c1 * ring[b, rj, NU + 3 * chain + a]
                    if j < m:
                        for c in range(N):
                            acc += slot_f[b, g + N * r + c] * ring[b, rn, col + 3 * c + a]
                    ring[b, rj, col + 3 * r + a] = acc
    slot_f[b, S_B:S_B + 6 * N] = 0.0
    slot_i[b, I_SPLIT], slot_i[b, I_SUFFIX], slot_i[b, I_NEWER] = m, k + 1, m
    slot_i[b, I_SUM_EPOCH] = slot_i[b, I_EPOCH]


@hot
def _back_frozen(b, k, m, ring, slot_f, slot_i, ctab, work):
    """e_k = Σᵢ cᵢ ν_{k+i} (i = 1..m-k) in O(1) a pose, amortised: as a queue of two stacks, the older samples
    k+1..s as suffix sums S_{k+1} (made by _split, O(m - k) once every m - k poses) and the newer ones s+1..m
    as one running sum B = Σ c_{i-s} ν_i, so that e_k = S_{k+1} + G^(s-k) B. Only positive powers of the
    contracting G: no inverse, nothing amplifies rounding."""
    ep, eo = work[10], work[11]
    ep[:] = 0.0
    eo[:] = 0.0
    if m == k:
        return
    cap = ring.shape[1]
    if not (slot_i[b, I_SUM_EPOCH] == slot_i[b, I_EPOCH] and slot_i[b, I_SUFFIX] <= k + 1 <= slot_i[b, I_SPLIT]
            and m >= slot_i[b, I_NEWER]):
        _split(b, k, m, ring, slot_f, slot_i, ctab)
    s = slot_i[b, I_SPLIT]
    _extend_tables(b, max(m - s, s - k), slot_f, slot_i, ctab)
    for j in range(slot_i[b, I_NEWER] + 1, m + 1):
        rj = j % cap
        for chain in range(2):
            for r in range(N):
                c = ctab[b, j - s, C_C + N * chain + r]
                for a in range(3):
                    slot_f[b, S_B + 3 * N * chain + 3 * r + a] += c * ring[b, rj, NU + 3 * chain + a]
    slot_i[b, I_NEWER] = m
    rk = (k + 1) % cap
    for chain in range(2):
        e, col, pw = work[10 + chain], SF + 3 * N * chain, C_POW + NN * chain
        for r in range(1 if chain == 0 else 0, 3):  # the rows the estimate uses: v and a; θ, ω and α
            for a in range(3):
                acc = ring[b, rk, col + 3 * r + a]
                for c in range(N):
                    acc += ctab[b, s - k, pw + N * r + c] * slot_f[b, S_B + 3 * N * chain + 3 * c + a]
                e[r, a] = acc


@hot
def _variances(b, k, m, ring, slot_f, slot_i, ctab, tp, to, work):
    """diag of the smoothed estimate's error covariance from the measurement noise alone, both chains, into
    slot_f[S_VAR:S_VAR+2N]; with frozen gains, once per number of samples ahead (tabled in ctab[:, L, 2N:4N],
    marked with the freeze's epoch in ctab[:, L, 4N])

    The error is (I + U_k) n_f(k) + ξ_k, n_f the filter's (covariance C_f) and ξ from the noise after k:
    U_{j-1} = G (U_j A_j - K_j F_j[0]), V_{j-1} = G (V_j + y yᵀ) Gᵀ, y = (I + U_j) K_j, A_j = F_j - K_j F_j[0]."""
    frozen = slot_i[b, I_STEADY] >= m - k + 1
    if frozen and ctab[b, m - k, C_EPOCH] == slot_i[b, I_EPOCH]:
        copy_into(slot_f[b, S_VAR:S_VAR + 2 * N], ctab[b, m - k, C_VAR:C_VAR + 2 * N])
        return
    cap = ring.shape[1]
    u, v, a, w, tmp, f, y = work[2], work[3], work[4], work[5], work[12], work[13], work[14][0]
    for chain in range(2):
        u[:] = 0.0
        v[:] = 0.0
        g, kc = GP + NN * chain, KG + N * chain
        for j in range(m, k, -1):
            rj, rg = j % cap, (j - 1) % cap
            transition(ring[b, rj, HH] / (tp if chain == 0 else to), f)
            for i in range(N):
                acc = ring[b, rj, kc + i]
                for c in range(N):
                    acc += u[i, c] * ring[b, rj, kc + c]
                    a[i, c] = f[i, c] - ring[b, rj, kc + i] * f[0, c]
                y[i] = acc
            for i in range(N):
                for c in range(N):
                    tmp[i, c] = v[i, c] + y[i] * y[c]
            _g_times(b, rg, g, tmp, w, ring)
            for i in range(N):
                for c in range(N):
                    acc = 0.0
                    for d in range(N):
                        acc += w[i, d] * ring[b, rg, g + N * c + d]
                    v[i, c] = acc
            for i in range(N):
                for c in range(N):
                    acc = -ring[b, rj, kc + i] * f[0, c]
                    for d in range(N):
                        acc += u[i, d] * a[d, c]
                    tmp[i, c] = acc
            _g_times(b, rg, g, tmp, u, ring)
        base = CF + NN * chain
        for i in range(N):
            acc = v[i, i]
            for c in range(N):
                for d in range(N):
                    acc += ((i == c) + u[i, c]) * ring[b, k % cap, base + N * c + d] * ((i == d) + u[i, d])
            slot_f[b, S_VAR + N * chain + i] = acc
    if frozen:
        copy_into(ctab[b, m - k, C_VAR:C_VAR + 2 * N], slot_f[b, S_VAR:S_VAR + 2 * N])
        ctab[b, m - k, C_EPOCH] = slot_i[b, I_EPOCH]


@hot
def _g_times(b, rg, g, x, out, ring):
    """out = G x, G the gain stored at ring row rg, column g."""
    for i in range(N):
        for c in range(N):
            acc = 0.0
            for d in range(N):
                acc += ring[b, rg, g + N * i + d] * x[d, c]
            out[i, c] = acc


@hot
def estimate_row(b, k, m, ring, slot_f, slot_i, ctab, tp, to, min_n, work, row):
    """Pose k's estimate from the samples up to m into row (OUTPUTS, then valid); returns n, the samples used."""
    cap = ring.shape[1]
    n = m - slot_i[b, I_SEG] + 1
    if n < min_n:
        row[:OUT_VALID] = np.nan
        row[OUT_VALID] = 0.0
        return n
    if slot_i[b, I_STEADY] >= m - k:
        _back_frozen(b, k, m, ring, slot_f, slot_i, ctab, work)
    else:
        _back_full(b, k, m, ring, work)
    _variances(b, k, m, ring, slot_f, slot_i, ctab, tp, to, work)
    rk, rm = k % cap, m % cap
    ep, eo, qs = work[10], work[11], work[8][2]
    quat_exp_right(ring[b, rk, QF:QF + 4], eo[0], qs)
    w, x, y, z = qs[0], qs[1], qs[2], qs[3]
    rot = work[9]  # R(qs), body -> world
    rot[0, 0], rot[0, 1], rot[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    rot[1, 0], rot[1, 1], rot[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    rot[2, 0], rot[2, 1], rot[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    for a in range(3):
        row[12 + a] = (ring[b, rk, PF + 3 + a] + ep[1, a]) / tp  # v_world
        row[15 + a] = (ring[b, rk, PF + 6 + a] + ep[2, a]) / tp**2  # a_world
        row[3 + a] = (ring[b, rk, OF + a] + eo[1, a]) / to  # omega
        row[9 + a] = (ring[b, rk, OF + 3 + a] + eo[2, a]) / to**2  # alpha
    _body_frame(row, rot, ring[b, rm, LAM], ring[b, rm, LAM + 1], slot_f[b, S_VAR:S_VAR + 2 * N], tp, to)
    for i in range(OUT_VALID):
        if not math.isfinite(row[i]):  # overflowed on absurd poses: invalid, never a number with valid true
            row[:OUT_VALID] = np.nan
            row[OUT_VALID] = 0.0
            return n
    row[OUT_VALID] = 1.0
    return n


@hot
def _body_frame(row, rot, lam_p, lam_o, var, tp, to):
    """v = Rᵀ v_world, a = Rᵀ a_world - ω × v, and every σ: first order, the components independent."""
    var_vw, var_aw = lam_p * var[1] / tp**2, lam_p * var[2] / tp**4
    var_th, var_w, var_al = lam_o * var[N], lam_o * var[N + 1] / to**2, lam_o * var[N + 2] / to**4
    vv = aa = ww = 0.0
    for a in range(3):
        row[a] = rot[0, a] * row[12] + rot[1, a] * row[13] + rot[2, a] * row[14]
        row[6 + a] = rot[0, a] * row[15] + rot[1, a] * row[16] + rot[2, a] * row[17]  # Rᵀ a_world, for now
        vv += row[a] ** 2
        aa += row[6 + a] ** 2
        ww += row[3 + a] ** 2
    for a in range(3):
        row[24 + a] = math.sqrt(var_aw + var_th * (aa - row[6 + a] ** 2) + var_w * (vv - row[a] ** 2)
                                + var_vw * (ww - row[3 + a] ** 2))
    sigma_w, sigma_al = math.sqrt(var_w), math.sqrt(var_al)
    for a in range(3):
        b1, b2 = (a + 1) % 3, (a + 2) % 3
        row[6 + a] -= row[3 + b1] * row[b2] - row[3 + b2] * row[b1]
        row[18 + a] = math.sqrt(var_vw + var_th * (vv - row[a] ** 2))
        row[21 + a] = sigma_w
        row[27 + a] = sigma_al
