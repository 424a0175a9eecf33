"""The window method's streaming kernel: many bodies' windows, as running sums, in one compiled pass.

Per body slot: a ring of its buffered poses (keys, x), and the sums (posedot.layout) of one
window [WLO, WHI) of them about a local anchor. A target's window is reached by adding the
samples that enter it and subtracting those that leave (both bounds only move forward), so a
pose costs two feature updates and touches its slot's few sums, not a prefix row per sample.
The helpers are inlined by LLVM (forceinline): a compiled call's reference counting of its array
arguments cost more than the work, and numba's own inlining (inline="always") took ~70 s to
compile the kernel cold, against ~20 s. Every 2Δt (or block of samples)
the anchor moves to the newest pose and the window's sums are recomputed exactly in the new
frame, so add/remove rounding never accumulates; a removal that cancels the rest's digits
(posedot.regression.cancelled) sums the window again at once, and a window far off its anchor
(off_anchor: an absurd pose as the anchor) is summed about its own target.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .compiled import hot
from .layout import N_FEATURES
from .regression import SQUARES, add_features, cancelled, direct_sums, is_narrow, off_anchor
from .samples import _OK, sample_problem
from .timebase import beyond

# per-slot integer state
_START, _END, _NEXT, _LO, _HAS_ANCHOR, _HAS_LAST, _USED, _SINCE_ANCHOR, _WLO, _WHI = range(10)
N_STATE = 10


@njit(cache=True, forceinline=True)
def _accumulate(kb, unit, xb, j, anchor_key, ax, inv_h, w, out):
    """out += w * the features of sample j about (anchor_key, ax)."""
    y = (xb[j, 0] - ax[0], xb[j, 1] - ax[1], xb[j, 2] - ax[2], xb[j, 3] - ax[3], xb[j, 4] - ax[4],
         xb[j, 5] - ax[5], xb[j, 6] - ax[6])
    add_features((kb[j] - anchor_key) * unit * inv_h, y, w, out)


@njit(cache=True, forceinline=True)
def _resum(Wb, lo, hi, kb, unit, xb, ak, ax, inv_h):
    """Wb = the sums of samples [lo, hi) about (ak, ax), exactly: from zero."""
    for f in range(N_FEATURES):
        Wb[f] = 0.0
    for j in range(lo, hi):
        _accumulate(kb, unit, xb, j, ak, ax, inv_h, 1.0, Wb)


@njit(cache=True, forceinline=True)
def _move(b, lo, hi, keys, x, W, st, anchor_key, anchor_x, unit, inv_h):
    """Slot b's running window to [lo, hi); both bounds only move forward."""
    Wb, kb, xb, ak, ax = W[b], keys[b], x[b], anchor_key[b], anchor_x[b]
    if lo >= st[b, _WHI]:  # no sample in common
        _resum(Wb, lo, hi, kb, unit, xb, ak, ax, inv_h)
    else:
        for j in range(st[b, _WHI], hi):
            _accumulate(kb, unit, xb, j, ak, ax, inv_h, 1.0, Wb)
        xx, yy, zz = Wb[SQUARES[0]], Wb[SQUARES[1]], Wb[SQUARES[2]]
        for j in range(st[b, _WLO], lo):
            _accumulate(kb, unit, xb, j, ak, ax, inv_h, -1.0, Wb)
        if st[b, _WLO] < lo and cancelled(Wb, xx, yy, zz):  # what left took the rest's digits
            _resum(Wb, lo, hi, kb, unit, xb, ak, ax, inv_h)
    st[b, _WLO] = lo
    st[b, _WHI] = hi


@njit(cache=True, forceinline=True)
def _emit(b, i, hi, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m):
    back, _, rel, res, back_n, _, narrow_n, _ = win
    lo = st[b, _LO]
    if back_n >= 0:
        while i - lo > back_n:
            lo += 1
    else:
        while beyond(keys[b, i], keys[b, lo], back, rel, res):
            lo += 1
    st[b, _LO] = lo
    kb = keys[b]
    _move(b, lo, hi, keys, x, W, st, anchor_key, anchor_x, unit, 1.0 / h)  # narrow or not: WLO stays LO
    if is_narrow(kb, unit, lo, hi, h, narrow_n) or off_anchor(W[b], anchor_x[b]):  # an absurd anchor, till the next
        direct_sums(kb, unit, x[b], lo, hi, i, 1.0 / h, o_sums[m], o_x[m])  # o_x[m]: scratch, written below
        o_delta[m] = 0.0
    else:
        for f in range(N_FEATURES):
            o_sums[m, f] = W[b, f]
        o_delta[m] = (kb[i] - anchor_key[b]) * unit / h
    o_body[m] = b
    o_key[m] = kb[i]
    for c in range(7):
        o_x[m, c] = x[b, i, c]
    o_n[m] = hi - lo
    return m + 1


@njit(cache=True, forceinline=True)
def _reset(b, st):
    st[b, _START] = st[b, _END] = st[b, _NEXT] = st[b, _LO] = st[b, _HAS_ANCHOR] = st[b, _WLO] = st[b, _WHI] = 0


@njit(cache=True, forceinline=True)
def _close(b, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m):
    """Emit every pending target of slot b (windows as they are) and empty its buffer."""
    _, fwd, rel, res, _, fwd_n, _, _ = win
    end = st[b, _END]
    hi = st[b, _NEXT] + 1
    for i in range(st[b, _NEXT], end):
        if hi < i + 1:
            hi = i + 1
        if fwd_n >= 0:
            hi = min(end, i + fwd_n + 1)
        else:
            while hi < end and not beyond(keys[b, hi], keys[b, i], fwd, rel, res):
                hi += 1
        m = _emit(b, i, hi, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
    _reset(b, st)
    return m


@njit(cache=True, forceinline=True)
def _compact(b, keys, x, st):
    """Slot b's live samples moved to the ring's start; False when they fill it (the caller grows it)."""
    start, end = st[b, _START], st[b, _END]
    live = end - start
    if live == keys.shape[1]:
        return False
    for j in range(live):
        keys[b, j] = keys[b, start + j]
        for c in range(7):
            x[b, j, c] = x[b, start + j, c]
    for k in (_END, _NEXT, _LO, _WLO, _WHI):
        st[b, k] -= start
    st[b, _START] = 0
    return True


@njit(cache=True, forceinline=True)
def _reanchor(b, j, keys, x, W, st, anchor_key, anchor_x, unit, inv_h):
    """The anchor to sample j, and the running window's sums recomputed exactly about it."""
    st[b, _SINCE_ANCHOR] = 0
    anchor_key[b] = keys[b, j]
    for c in range(7):
        anchor_x[b, c] = x[b, j, c]
    st[b, _HAS_ANCHOR] = 1
    _resum(W[b], st[b, _WLO], st[b, _WHI], keys[b], unit, x[b], anchor_key[b], anchor_x[b], inv_h)


@njit(cache=True, forceinline=True)
def _take_pose(b, s, q, st, last_q, last_key, key):
    """The pose's quaternion, normalised and on the side of the slot's previous one, as the slot's last."""
    nn = np.sqrt(q[s, 0] * q[s, 0] + q[s, 1] * q[s, 1] + q[s, 2] * q[s, 2] + q[s, 3] * q[s, 3])
    sign = 1.0
    if st[b, _HAS_LAST]:
        dot = 0.0
        for c in range(4):
            dot += q[s, c] / nn * last_q[b, c]
        if dot < 0:
            sign = -1.0
    last_key[b] = key
    st[b, _HAS_LAST] = 1
    st[b, _USED] = 1
    for c in range(4):
        last_q[b, c] = sign * q[s, c] / nn


@hot
def _push(slots, t, p, q, valid, first, keys, x, W, st, anchor_key, anchor_x, last_key, last_q,
          unit, win, gap, reanchor_after, h, tol, centered, flush_all,
          codes, o_body, o_key, o_x, o_sums, o_delta, o_n):
    """Process samples first.. in order; returns (targets emitted, index of the first sample not done).

    Stops early (returning that index) when a slot's buffer is full, for the
    caller to grow the arrays and call again from there. win: (back, fwd, rel,
    res, back_n, fwd_n, narrow_n, reanchor_n), see Window.reach and Window.counts.
    """
    fwd, rel, res, fwd_n, reanchor_n = win[1], win[2], win[3], win[5], win[7]
    cap = keys.shape[1]
    inv_h = 1.0 / h
    m = 0
    if flush_all:
        for b in range(st.shape[0]):
            if st[b, _USED] and st[b, _END] > st[b, _NEXT]:
                m = _close(b, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            _reset(b, st)
        return m, len(slots)
    for s in range(first, len(slots)):
        b = slots[s]
        key = t[s]
        if not valid[s]:  # tracking lost: a gap
            if st[b, _END] > st[b, _NEXT]:
                m = _close(b, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            else:
                _reset(b, st)
            codes[s] = _OK
            continue
        code = sample_problem(key, st[b, _HAS_LAST], last_key[b], p[s], q[s], tol)
        if code != _OK:
            codes[s] = code
            continue
        if st[b, _END] == cap and not _compact(b, keys, x, st):
            return m, s  # grow and call again
        codes[s] = _OK
        if st[b, _END] > st[b, _START] and key - last_key[b] > gap:
            m = _close(b, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
        _take_pose(b, s, q, st, last_q, last_key, key)
        if centered and fwd_n < 0:
            while st[b, _NEXT] < st[b, _END] and beyond(key, keys[b, st[b, _NEXT]], fwd, rel, res):
                m = _emit(b, st[b, _NEXT], st[b, _END], keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
                st[b, _NEXT] += 1
        j = st[b, _END]
        keys[b, j] = key
        for c in range(3):
            x[b, j, c] = p[s, c]
        for c in range(4):
            x[b, j, 3 + c] = last_q[b, c]
        st[b, _END] = j + 1
        st[b, _SINCE_ANCHOR] += 1
        stale = st[b, _SINCE_ANCHOR] > reanchor_n if reanchor_n > 0 else key - anchor_key[b] > reanchor_after
        if not st[b, _HAS_ANCHOR] or stale:
            _reanchor(b, j, keys, x, W, st, anchor_key, anchor_x, unit, inv_h)
        if centered and fwd_n >= 0:  # a sample window is complete with its fwd_n-th sample
            while st[b, _END] - 1 - st[b, _NEXT] >= fwd_n:
                i = st[b, _NEXT]
                m = _emit(b, i, i + fwd_n + 1, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
                st[b, _NEXT] += 1
        if not centered:
            m = _emit(b, j, j + 1, keys, x, W, st, anchor_key, anchor_x, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            st[b, _NEXT] = j + 1
        st[b, _START] = min(st[b, _LO], st[b, _NEXT])
    return m, len(slots)
