"""The fixed-lag smoother's compiled step: a Kalman filter forward, Rauch-Tung-Striebel back over the lag.

Per body ("slot") a ring of its last samples holds what the backward pass
needs: the filtered states, each update's innovation ν and correction K·ν,
the gains G, and K S Kᵀ for the covariance. Pose k's estimate uses the
samples up to t_k + lag (or its segment's end), running
e_{j-1} = G_{j-1} (K_j ν_j + e_j) from the newest of them back to k, where
e = x_smoothed - x_filtered (RTS). The same kernel serves batch and
streaming, so they agree exactly. The chains are in smoother_model.

Steady state: the covariance (gains, C_f) steps by a reference step while
the actual steps stay within BAND of it (jittered stamps), and by the step
itself otherwise (a dropped frame, a new rate); the state always moves by
the actual step. Once a covariance step leaves P_f within STEADY_REL of the
last, the gains are frozen and reused while the reference holds: then
e_k = Σᵢ cᵢ ν_{k+i} with cᵢ = Gⁱ K, and σ is computed once per number of
samples ahead.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import copy_into, hot
from .smoother_model import N, noise_step, predict_cov, quat_exp_right, quat_log_between, smoother_gain, start_cov, transition, update_cov


def _blocks(*sizes):
    """Where consecutive blocks of these sizes start, and (last) where they end."""
    starts, at = [], 0
    for size in sizes:
        starts.append(at)
        at += size
    return (*starts, at)


NN = N * N
# per-sample ring columns: filtered position chain (N×3), nominal q, filtered ω α ζ ((N-1)×3), the innovations
# (2×3), the corrections K ν (N×3 each), RTS gains to the next sample (N×N each), K (N each), the filter's error
# covariance from the measurement noise alone C_f (N×N each), the step h, the noise scales, the frozen backward
# pass's suffix sums (N×3 each, smoother_back), the pose as given
PF, QF, OF, NU, DP, DO, GP, KG, CF, HH, LAM, SF, RAW, N_RING = _blocks(
    3 * N, 4, 3 * (N - 1), 6, 3 * N, 3 * N, 2 * NN, 2 * N, 2 * NN, 1, 2, 6 * N, 7)
# per-slot float state: P_f and C_f of both chains, the scales' sums, σ² cached, the covariance's step, the frozen
# gains G, C_f, K and S, the reference step and the steps' running mean, the frozen pass's newer sum (N×3 each),
# the time scales in use (position, orientation), the adaptive bandwidth's scouts (smoother_adapt) and their step
LEVELS = 11  # adaptive: time scales base · LEVEL_STEP^i, i < LEVELS (to 32×: slow motion wants ~16-32×)
HORIZON = 3  # adaptive: samples ahead a scout predicts (past the 120 Hz knots of interpolated mocap)
SC_X, SC_D, SC_CRIT, SC_PRED, SC_W = _blocks(3 * (N - 1), 3, 1, 3 * HORIZON)
# adaptive: each level's steady state per chain (P_f, C_f, G, K, S), for the step S_LVH, made S_LVAGE poses ago
LV_PF, LV_CF, LV_G, LV_K, LV_S, LV_W = _blocks(NN, NN, NN, N, 1)
S_PF, S_CF, S_LAM, S_VAR, S_H, S_G, S_CFZ, S_K, S_S, S_HREF, S_HMEAN, S_B, S_T, S_SC, S_LV, S_LVH, S_LVAGE, \
    N_SLOT_F = _blocks(2 * NN, 2 * NN, 4, 2 * N, 1, 2 * NN, 2 * NN, 2 * N, 2, 1, 1, 6 * N, 2, LEVELS * SC_W,
                       2 * LEVELS * LV_W, 1, 1)
# per-slot integer state: samples seen, next to estimate, segment start, frozen run, frozen flag, c's length,
# the freeze's epoch (σ tabled under it), the segment open; the frozen pass's split sample, the first sample with
# a suffix sum, the newest sample in the newer sum, and the epoch they were made under; adaptive: the levels
# (0: fixed time scales), the level in use, the switches made, the level the last decision wanted and the sample
# of a drop's second look
I_END, I_NEXT, I_SEG, I_STEADY, I_FROZEN, I_C_LEN, I_EPOCH, I_OPEN, I_SPLIT, I_SUFFIX, I_NEWER, I_SUM_EPOCH, I_ADAPT, \
    I_LEVEL, I_SWITCHES, I_WANTED, I_RECHECK = range(17)
N_SLOT_I = 17
# per-slot table columns (ctab, one row per count i of samples): c_i = G^i K (N each), σ² for lag length i (2N),
# the epoch those σ² are of, G^i (N×N each)
C_C, C_VAR, C_EPOCH, C_POW, C_WIDTH = _blocks(2 * N, 2 * N, 1, 2 * NN)
N_WORK = 16
OUTLIER = 1e4  # σ: a pose this far off (a ghost marker, a corrupt value) restarts the segment at it...
QUIET = 1e-6  # ...with σ at least this (m, rad): noise-free data's rounding-level innovations gate nothing
INFORMATIVE = N  # a segment's first N innovations fit its polynomial exactly and say nothing of the noise
STEADY_REL = 1e-6
BAND = 0.25  # steps within this of the reference step share its gains: jitter up to ±25 %
MEAN_STEPS = 64


@hot
def start_segment(b, j, p, q, ring, slot_f, slot_i, cap, tp, to, work):
    """Sample j opens a segment at the time scales (tp, to): the state is the pose itself, its derivatives unknown."""
    r = j % cap
    slot_f[b, S_T], slot_f[b, S_T + 1] = tp, to
    slot_i[b, I_LEVEL], slot_i[b, I_WANTED], slot_i[b, I_RECHECK] = 0, 0, -1
    ring[b, r, :RAW] = 0.0
    for a in range(3):
        ring[b, r, PF + a] = p[a]
    nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        ring[b, r, QF + i] = q[i] / nq
    pf = work[2]
    start_cov(pf)
    slot_f[b, S_CF:S_CF + 2 * NN] = 0.0
    for chain in range(2):
        for i in range(N):
            for k in range(N):
                slot_f[b, S_PF + NN * chain + N * i + k] = pf[i, k]
        slot_f[b, S_CF + NN * chain] = ring[b, r, CF + NN * chain] = 1.0  # x = z: the noise in state 0 alone
        ring[b, r, LAM + chain] = np.nan
    slot_f[b, S_LAM:S_LAM + 4] = 0.0
    slot_f[b, S_HREF] = slot_f[b, S_HMEAN] = 0.0
    slot_i[b, I_SEG] = j
    slot_i[b, I_STEADY] = slot_i[b, I_FROZEN] = slot_i[b, I_C_LEN] = 0
    slot_i[b, I_SUM_EPOCH] = -1


@hot
def _covariances(b, r, rp, h, ring, slot_f, slot_i, tp, to, work):
    """Both chains' covariance step, or the frozen one; F into work[0..1], K into work[6][chain], S into
    work[6][2, chain]. Stores G (at rp), K S Kᵀ and diag P_f (at r)."""
    for chain in range(2):
        transition(h / (tp if chain == 0 else to), work[chain])
    h_cov = _covariance_step(b, h, slot_f)
    if slot_i[b, I_FROZEN] and abs(h_cov - slot_f[b, S_H]) <= STEADY_REL * slot_f[b, S_H]:
        copy_into(ring[b, rp, GP:GP + 2 * NN], slot_f[b, S_G:S_G + 2 * NN])
        copy_into(ring[b, r, CF:CF + 2 * NN], slot_f[b, S_CFZ:S_CFZ + 2 * NN])
        copy_into(ring[b, r, KG:KG + 2 * N], slot_f[b, S_K:S_K + 2 * N])
        for chain in range(2):
            for i in range(N):
                work[6][chain, i] = slot_f[b, S_K + N * chain + i]
            work[6][2, chain] = slot_f[b, S_S + chain]
        slot_i[b, I_STEADY] += 1
        return
    converged = True
    pp, pf, g = work[2], work[3], work[4]
    f_cov = work[12]
    for chain in range(2):
        u = h_cov / (tp if chain == 0 else to)
        transition(u, f_cov)
        base = S_PF + NN * chain
        for i in range(N):
            for k in range(N):
                pf[i, k] = slot_f[b, base + N * i + k]
        predict_cov(pf, u, f_cov, pp)
        smoother_gain(pf, f_cov, pp, g, work[5])
        for i in range(NN):
            ring[b, rp, GP + NN * chain + i] = g[i // N, i % N]
        gain = work[6][chain]
        s = update_cov(pp, pf, gain)
        work[6][2, chain] = s
        for i in range(N):
            old = slot_f[b, base + (N + 1) * i]
            converged = converged and abs(pf[i, i] - old) <= STEADY_REL * abs(old)
            ring[b, r, KG + N * chain + i] = gain[i]
            for k in range(N):
                slot_f[b, base + N * i + k] = pf[i, k]
        converged = _noise_cov(b, r, chain, f_cov, gain, ring, slot_f, work) and converged
    if converged and abs(h_cov - slot_f[b, S_H]) <= STEADY_REL * h_cov:  # freeze what this step made
        copy_into(slot_f[b, S_G:S_G + 2 * NN], ring[b, rp, GP:GP + 2 * NN])
        copy_into(slot_f[b, S_CFZ:S_CFZ + 2 * NN], ring[b, r, CF:CF + 2 * NN])
        copy_into(slot_f[b, S_K:S_K + 2 * N], ring[b, r, KG:KG + 2 * N])
        for chain in range(2):
            slot_f[b, S_S + chain] = work[6][2, chain]
        slot_i[b, I_FROZEN], slot_i[b, I_STEADY], slot_i[b, I_C_LEN] = 1, 1, 0
        slot_i[b, I_EPOCH] += 1  # the σ tabled under the last gains are void
    else:
        slot_i[b, I_FROZEN] = slot_i[b, I_STEADY] = 0
    slot_f[b, S_H] = h_cov


@hot
def _covariance_step(b, h, slot_f):
    """The step the covariance takes: the reference step while h stays within BAND of it, else h itself (a
    dropped frame, a new rate), and the running mean of the steps becomes the reference. The state always
    moves by h itself."""
    mean = slot_f[b, S_HMEAN]
    mean = h if mean == 0.0 else mean + (h - mean) / MEAN_STEPS
    slot_f[b, S_HMEAN] = mean
    ref = slot_f[b, S_HREF]
    if abs(h - ref) <= BAND * ref:
        return ref
    slot_f[b, S_HREF] = mean
    return h


@hot
def _noise_cov(b, r, chain, f, gain, ring, slot_f, work):
    """C_f = A C_f Aᵀ + K Kᵀ with A = (I - K H) F: the filter's error from unit white measurement noise alone
    (the motion taken as known). Stores it at r; returns whether its diagonal stayed within STEADY_REL."""
    a, c, tmp = work[13], work[14], work[15]
    base = S_CF + NN * chain
    for i in range(N):
        for k in range(N):
            a[i, k] = f[i, k] - gain[i] * f[0, k]
            c[i, k] = slot_f[b, base + N * i + k]
    noise_step(a, c, gain, tmp)
    steady = True
    for i in range(N):
        old = slot_f[b, base + (N + 1) * i]
        steady = steady and abs(c[i, i] - old) <= STEADY_REL * abs(old)
        for k in range(N):
            ring[b, r, CF + NN * chain + N * i + k] = slot_f[b, base + N * i + k] = c[i, k]
    return steady


@hot
def _correct(b, r, chain, nu, s, ring, work):
    """Store ν and K ν; add K ν to the predicted state work[7]; returns ν·ν / (3 s)."""
    x, gain = work[7], work[6][chain]
    dcol = DP if chain == 0 else DO
    for a in range(3):
        ring[b, r, NU + 3 * chain + a] = nu[a]
        for i in range(N):
            d = gain[i] * nu[a]
            ring[b, r, dcol + 3 * i + a] = d
            x[i, a] += d
    return (nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]) / (3.0 * s)


@hot
def _innovation_var(b, rp, chain, f, ring):
    """1 + (F C_f Fᵀ)₀₀: the innovation's variance from the measurement noise alone, in its units.

    With it the innovations estimate the noise's variance without the bias that the model's
    process noise (which smooth motion does not have) would give: E[ν²/S] < 1 there."""
    acc = 0.0
    for i in range(N):
        for k in range(N):
            acc += f[0, i] * ring[b, rp, CF + NN * chain + N * i + k] * f[0, k]
    return 1.0 + acc


@hot
def _states(b, r, rp, p, q, ring, work):
    """Both chains' predict and update; returns the normalised innovations squared (position, orientation)."""
    x, nu, phi, q_pred = work[7], work[8][0], work[8][1], work[8][2]
    f = work[0]
    for a in range(3):
        for i in range(N):
            acc = 0.0
            for k in range(i, N):
                acc += f[i, k] * ring[b, rp, PF + 3 * k + a]
            x[i, a] = acc
        nu[a] = p[a] - x[0, a]
    nis_p = _correct(b, r, 0, nu, _innovation_var(b, rp, 0, f, ring), ring, work)
    for i in range(N):
        for a in range(3):
            ring[b, r, PF + 3 * i + a] = x[i, a]
    # orientation: θ (state 0) is 0 after every update, folded into the nominal q
    f = work[1]
    for a in range(3):
        for i in range(N):
            acc = 0.0
            for k in range(max(i, 1), N):
                acc += f[i, k] * ring[b, rp, OF + 3 * (k - 1) + a]
            x[i, a] = acc
        phi[a] = x[0, a]
    quat_exp_right(ring[b, rp, QF:QF + 4], phi, q_pred)
    quat_log_between(q_pred, q, nu)
    nis_o = _correct(b, r, 1, nu, _innovation_var(b, rp, 1, f, ring), ring, work)
    for a in range(3):
        phi[a] = x[0, a] - phi[a]  # the update's rotation alone: q_pred holds the prediction's
    quat_exp_right(q_pred, phi, ring[b, r, QF:QF + 4])
    for i in range(1, N):
        for a in range(3):
            ring[b, r, OF + 3 * (i - 1) + a] = x[i, a]
    return nis_p, nis_o


@hot
def forward(b, j, key, p, q, h, ring, slot_f, slot_i, tau, work):
    """The filter's step for sample j (the slot's j-th) of slot b, h seconds after the one before, at the slot's
    time scales.

    Returns False, and leaves the step for the caller to undo by a new segment, when the pose is an
    outlier: its innovation is not finite, or over OUTLIER sigma of the noise the segment has shown."""
    cap = ring.shape[1]
    r, rp = j % cap, (j - 1) % cap
    _covariances(b, r, rp, h, ring, slot_f, slot_i, slot_f[b, S_T], slot_f[b, S_T + 1], work)
    ring[b, r, HH] = h
    nis = _states(b, r, rp, p, q, ring, work)
    for chain in range(2):
        lam, den = slot_f[b, S_LAM + 2 * chain], slot_f[b, S_LAM + 2 * chain + 1]
        # 3 nis = |ν|²/s against the variance per axis: one axis OUTLIER σ off is enough
        if not math.isfinite(nis[chain]) or (den > 0 and 3.0 * nis[chain] > OUTLIER**2 * max(lam / den, QUIET**2)):
            return False
    beta = math.exp(-h / tau)
    informative = j - slot_i[b, I_SEG] >= INFORMATIVE
    for chain in range(2):
        lam = S_LAM + 2 * chain
        slot_f[b, lam] = beta * slot_f[b, lam] + (nis[chain] if informative else 0.0)
        slot_f[b, lam + 1] = beta * slot_f[b, lam + 1] + (1.0 if informative else 0.0)
        den = slot_f[b, lam + 1]
        ring[b, r, LAM + chain] = slot_f[b, lam] / den if den > 0 else np.nan
    return True
