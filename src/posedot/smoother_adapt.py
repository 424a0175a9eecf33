"""smoothing="adaptive": the smoother's time scales follow the motion, chosen by how well each predicts.

Beside the smoother, LEVELS scout filters track the orientation, scout i with
the time scale T_o · LEVEL_STEP^i and steady-state gains. Each predicts the
orientation HORIZON samples ahead; the squared error of that prediction, once
the sample arrives, goes into an exponential mean over CRIT_TAU seconds.
Every DECIDE seconds of the segment (counted in samples from its start, at
level 0) the smoother moves to the level whose mean, times MARGIN^i, is
least; both chains scale together. A drop of more than one level needs a
second look CONFIRM later that still wants it (it drops one meanwhile): a
burst of the real noise then costs a level, not five, and a motion onset
CONFIRM of delay. Predicting past the next sample matters:
BROAD's mocap is 120 Hz interpolated to 285.7 Hz, and a one-step prediction
rewards following the interpolated noise. A switch rescales the smoother's
live ring to the new scale (the chains' states are x⁽ⁱ⁾Tⁱ, so its pending
estimates do not move) and loads the new level's steady covariance and gains
(tabled per segment and step size, at most once in REBUILD poses), so nothing reconverges. The choices depend on
the segment's history: a replay from its start makes the same ones, a replay
from later may switch at other samples.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import hot
from .smoother_kernel import (
    CF,
    DO,
    DP,
    GP,
    HORIZON,
    I_C_LEN,
    I_END,
    I_EPOCH,
    I_FROZEN,
    I_LEVEL,
    I_NEXT,
    I_RECHECK,
    I_SEG,
    I_STEADY,
    I_SUM_EPOCH,
    I_SWITCHES,
    I_WANTED,
    KG,
    LEVELS,
    LV_CF,
    LV_G,
    LV_K,
    LV_PF,
    LV_S,
    LV_W,
    NN,
    OF,
    PF,
    QF,
    S_CF,
    S_CFZ,
    S_G,
    S_H,
    S_K,
    S_LV,
    S_LVAGE,
    S_LVH,
    S_PF,
    S_S,
    S_SC,
    S_T,
    SC_CRIT,
    SC_D,
    SC_PRED,
    SC_W,
    SC_X,
)
from .smoother_model import N, noise_step, predict_cov, quat_log_between, smoother_gain, start_cov, transition, update_cov

LEVEL_STEP = math.sqrt(2.0)
CRIT_TAU = 0.25  # s: the prediction errors' memory
MARGIN = 1.1  # a level's mean error is weighed by MARGIN^i: longer scales must predict clearly better
WARM = 4 * HORIZON  # samples of a segment before its scouts' errors count
TABLE_REL = 1e-6  # the steady tables are remade when the reference step moves this much (smoother_kernel.STEADY_REL)
STEADY_ITERATIONS = 2000  # ample to 1e-6 up to ~5 kHz; past it (1 ns steps) the tables stay approximate
REBUILD = 64  # poses: the tables are remade at most this often (a new step, a new segment), whatever the input
DECIDE = 0.25  # s: the level is chosen this often (a switch costs the lag's worth of full backward passes)
CONFIRM = DECIDE / 2  # s: a drop of more than one level is looked at again this much later (0.1 and 0.19 did worse)
SCALES = tuple(LEVEL_STEP**i for i in range(LEVELS))  # constants, not a pow per level and pose
WEIGHTS = tuple(MARGIN**i for i in range(LEVELS))


@hot
def start_scouts(b, slot_f):
    """The segment's first pose: every scout at it, at rest, with no errors yet. The steady tables are made anew
    for its own step, so that it is estimated as if it were alone, unless the last were made under REBUILD poses
    ago (a stream of tiny segments then reuses them: a bound on their cost, ~1 ms each)."""
    slot_f[b, S_SC:S_SC + LEVELS * SC_W] = 0.0
    if slot_f[b, S_LVAGE] >= REBUILD:
        slot_f[b, S_LVH] = 0.0


@hot
def _steady_tables(b, h, tp, to, slot_f, work):
    """Every level's steady state for steps of h, both chains: the covariance recursion of
    smoother_kernel._covariances run until it would freeze, so that a switch starts frozen."""
    pf, pp, f, g, gain, a, c, tmp = work[2], work[3], work[4], work[5], work[6][0], work[13], work[14], work[15]
    for level in range(LEVELS):
        for chain in range(2):
            u = h / ((tp if chain == 0 else to) * SCALES[level])
            transition(u, f)
            start_cov(pf)
            c[:] = 0.0
            c[0, 0] = 1.0
            for _ in range(STEADY_ITERATIONS):
                predict_cov(pf, u, f, pp)
                smoother_gain(pf, f, pp, g, work[12])
                old_p, old_c = pf[N - 1, N - 1], c[N - 1, N - 1]
                s = update_cov(pp, pf, gain)
                for i in range(N):
                    for k in range(N):
                        a[i, k] = f[i, k] - gain[i] * f[0, k]
                noise_step(a, c, gain, tmp)
                if abs(pf[N - 1, N - 1] - old_p) <= TABLE_REL * old_p and abs(c[N - 1, N - 1] - old_c) <= TABLE_REL * old_c:
                    break
            o = S_LV + LV_W * (2 * level + chain)
            for i in range(N):
                for k in range(N):
                    slot_f[b, o + LV_PF + N * i + k] = pf[i, k]
                    slot_f[b, o + LV_CF + N * i + k] = c[i, k]
                    slot_f[b, o + LV_G + N * i + k] = g[i, k]
                slot_f[b, o + LV_K + i] = gain[i]
            slot_f[b, o + LV_S] = s
    slot_f[b, S_LVH] = h


@hot
def _load_level(b, level, h, slot_f, slot_i):
    """The smoother's covariances and gains at the level's steady state, frozen if the tables are of this step
    (else the covariance steps on from there and freezes when it settles, as after a segment's start)."""
    for chain in range(2):
        o = S_LV + LV_W * (2 * level + chain)
        for i in range(NN):
            slot_f[b, S_PF + NN * chain + i] = slot_f[b, o + LV_PF + i]
            slot_f[b, S_CF + NN * chain + i] = slot_f[b, S_CFZ + NN * chain + i] = slot_f[b, o + LV_CF + i]
            slot_f[b, S_G + NN * chain + i] = slot_f[b, o + LV_G + i]
        for i in range(N):
            slot_f[b, S_K + N * chain + i] = slot_f[b, o + LV_K + i]
        slot_f[b, S_S + chain] = slot_f[b, o + LV_S]
    slot_f[b, S_H] = h
    slot_i[b, I_FROZEN] = 1 if abs(slot_f[b, S_LVH] - h) <= TABLE_REL * h else 0
    slot_i[b, I_STEADY], slot_i[b, I_C_LEN] = 0, 0
    slot_i[b, I_SUM_EPOCH] = -1
    slot_i[b, I_EPOCH] += 1


@hot
def _scout_step(b, i, n, h, h_ref, to, slot_f, z_rel, move, ahead):
    """Scout i's filter step (its gains: the level's steady orientation gains), to first order about the
    smoother's own nominal orientation q̂: the scout's is q̂ turned by a small offset δ (both follow the same
    poses). z_rel = Log(q̂⁻¹ z) of the new pose against q̂ before this step, move = Log(q̂⁻¹ q̂') the smoother's
    own turn this step, ahead = Log(q̂⁻¹ z) against q̂ of HORIZON samples ago. Returns the squared error of the
    scout's prediction made then."""
    o, kg = S_SC + SC_W * i, S_LV + LV_W * (2 * i + 1) + LV_K
    scale = to * SCALES[i]
    c1 = h / scale
    c2, c3 = c1 * c1 / 2.0, c1 * c1 * c1 / 6.0
    slot = o + SC_PRED + 3 * (n % HORIZON)
    err = 0.0
    for a in range(3):
        w, al, ze = slot_f[b, o + SC_X + a], slot_f[b, o + SC_X + 3 + a], slot_f[b, o + SC_X + 6 + a]
        phi = c1 * w + c2 * al + c3 * ze
        nu = z_rel[a] - slot_f[b, o + SC_D + a] - phi
        slot_f[b, o + SC_X + a] = w + c1 * al + c2 * ze + slot_f[b, kg + 1] * nu
        slot_f[b, o + SC_X + 3 + a] = al + c1 * ze + slot_f[b, kg + 2] * nu
        slot_f[b, o + SC_X + 6 + a] = ze + slot_f[b, kg + 3] * nu
        slot_f[b, o + SC_D + a] += phi + slot_f[b, kg] * nu - move[a]
        if n > HORIZON:  # the prediction made HORIZON samples ago, for this pose (the first step is sample 1)
            d = ahead[a] - slot_f[b, slot + a]
            err += d * d
    u = HORIZON * h_ref / scale
    for a in range(3):  # the prediction for HORIZON samples ahead, against q̂ now
        slot_f[b, slot + a] = slot_f[b, o + SC_D + a] + u * slot_f[b, o + SC_X + a] \
            + u * u / 2.0 * slot_f[b, o + SC_X + 3 + a] + u * u * u / 6.0 * slot_f[b, o + SC_X + 6 + a]
    return err


@hot
def adapt(b, j, q, h, h_ref, ring, slot_f, slot_i, tp, to, work):
    """After the smoother's step for sample j (I_END is j + 1): step the scouts, and move the smoother to the level
    they favour. h_ref: the steps' reference (the scouts' gains are approximate within a few % of it)."""
    slot_f[b, S_LVAGE] += 1.0
    stale = abs(h_ref - slot_f[b, S_LVH]) > TABLE_REL * h_ref
    if slot_f[b, S_LVH] == 0.0 or (stale and slot_f[b, S_LVAGE] >= REBUILD):
        _steady_tables(b, h_ref, tp, to, slot_f, work)
        slot_f[b, S_LVAGE] = 0.0
    n = j - slot_i[b, I_SEG]
    cap = ring.shape[1]
    z_rel, move, ahead = work[8][0], work[8][1], work[8][2]
    quat_log_between(ring[b, (j - 1) % cap, QF:QF + 4], q, z_rel)
    quat_log_between(ring[b, (j - 1) % cap, QF:QF + 4], ring[b, j % cap, QF:QF + 4], move)
    if n > HORIZON:
        quat_log_between(ring[b, (j - HORIZON) % cap, QF:QF + 4], q, ahead)
    beta = math.exp(-h / CRIT_TAU)
    best, best_w = slot_i[b, I_LEVEL], np.inf
    for i in range(LEVELS):
        err = _scout_step(b, i, n, h, h_ref, to, slot_f, z_rel, move, ahead)
        c = S_SC + SC_W * i + SC_CRIT
        if n >= WARM:
            slot_f[b, c] = beta * slot_f[b, c] + err
        weighed = slot_f[b, c] * WEIGHTS[i]
        if weighed < best_w:
            best, best_w = i, weighed
    level = slot_i[b, I_LEVEL]
    every = max(1, int(round(DECIDE / h_ref)))
    if n % every != 0 and n != slot_i[b, I_RECHECK]:
        return
    best = choose(best, level, b, n, max(1, int(round(CONFIRM / h_ref))), slot_i)
    if n >= 2 * WARM and best != level:
        rescale(b, SCALES[best] / SCALES[level], ring, slot_f, slot_i, work)
        _load_level(b, best, slot_f[b, S_H], slot_f, slot_i)
        slot_i[b, I_LEVEL] = best
        slot_i[b, I_SWITCHES] += 1
        slot_f[b, S_T], slot_f[b, S_T + 1] = tp * SCALES[best], to * SCALES[best]


@hot
def choose(best, level, b, n, confirm, slot_i):
    """The level a decision at sample n moves to, given the scouts' best: any rise, a drop of one, or a larger
    drop that the decision before also wanted (else one level down, and another look `confirm` samples on)."""
    wanted = best
    if best < level - 1 and slot_i[b, I_WANTED] > best:
        best = level - 1
        slot_i[b, I_RECHECK] = n + confirm
    slot_i[b, I_WANTED] = wanted
    return best


@hot
def rescale(b, rho, ring, slot_f, slot_i, work):
    """Both chains to time scales rho times longer: state i (x⁽ⁱ⁾Tⁱ) by rhoⁱ, over the live ring rows (their
    gains, corrections and covariances too, so the backward pass runs in one scale)."""
    cap = ring.shape[1]
    pw = work[12].reshape(NN)  # rho^i, i < 2N
    pw[0] = 1.0
    for i in range(1, 2 * N):
        pw[i] = pw[i - 1] * rho
    for j in range(min(slot_i[b, I_NEXT], slot_i[b, I_END] - 1), slot_i[b, I_END]):
        r = j % cap
        for i in range(N):
            for a in range(3):
                ring[b, r, PF + 3 * i + a] *= pw[i]
                ring[b, r, DP + 3 * i + a] *= pw[i]
                ring[b, r, DO + 3 * i + a] *= pw[i]
                if i:
                    ring[b, r, OF + 3 * (i - 1) + a] *= pw[i]
            for chain in range(2):
                ring[b, r, KG + N * chain + i] *= pw[i]
                for c in range(N):
                    ring[b, r, CF + NN * chain + N * i + c] *= pw[i + c]
                    ring[b, r, GP + NN * chain + N * i + c] *= pw[i] / pw[c]
