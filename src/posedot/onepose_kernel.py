"""The compiled side of onepose: a one-body engine's arena, and one entry per method and time type that pushes
one pose.

Every argument of a compiled call costs its unboxing (~0.1 µs an array,
~0.02 µs a number), as much as the push itself once there are twenty. So a
one-body engine keeps everything in one arena of 8-byte words: its settings
in the first words, then each of its arrays as a view of a region of it
(int64 and bool regions through a view of the words), then the result rows.
An entry takes the pose as eight numbers and the arena, reads the settings
and carves the views again, and runs the same kernel as the engine's
generic push on them. The entries count no references (posedot.compiled):
numba would count each view they pass on, at the kernel's entry and exit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .compiled import hot
from .layout import N_FEATURES
from .rowview import N_COL, P_COL, Q_COL, ROW, T_COL
from .smoother import _push as _smoother_push
from .smoother_kernel import C_WIDTH as _C_WIDTH
from .smoother_kernel import LEVELS, N_RING, N_SLOT_F, N_SLOT_I, N_WORK
from .smoother_model import N
from .solve import solve_windows
from .window_stream import N_STATE as _N_STATE
from .window_stream import _push as _window_push

# the settings in the arena's first words: int64 ones, then float64, then in the keys' type
(WH_CAP, WH_BACK_N, WH_FWD_N, WH_NARROW_N, WH_REANCHOR_N, WH_CENTERED, WH_MIN_SAMPLES,
 WH_UNIT, WH_REL, WH_H, WH_TOL,
 WH_BACK, WH_FWD, WH_RES, WH_GAP, WH_REANCHOR_AFTER, WH_END) = range(17)
SH_CAP, SH_MIN_N, SH_UNIT, SH_REL, SH_TP, SH_TO, SH_TAU, SH_TOL, SH_GAP, SH_RES, SH_LAGS = range(11)
SH_END = SH_LAGS + LEVELS  # the lag at each level (Smoothing.lags)

# scratch columns after a result row: the window sums and the target's local time (window method), the slot of
# each estimate (always 0). One push fills at most cap + 1 rows (a gap closing every buffered pose, then the
# new one's); a row more takes the pose in.
_SUMS = ROW
_DELTA = _SUMS + N_FEATURES
_SLOT = _DELTA + 1
WIDTH = _SLOT + 1
N_INTS = 3  # the pose's slot (0), its rejection code, its valid flag (1)
CODE = 1


def window_words(cap: int) -> int:
    """Words of a window engine's arena of capacity cap (window_views checks it)."""
    return WH_END + _N_STATE + N_INTS + cap + 2 + 7 * cap + N_FEATURES + 11 + (cap + 2) * WIDTH


def smoother_words(cap: int) -> int:
    return SH_END + N_SLOT_I + N_INTS + cap + 2 + N_SLOT_F + cap * N_RING + (cap + 1) * _C_WIDTH + N_WORK * N * N \
        + (cap + 2) * WIDTH


@njit(cache=True, inline="always")
def _scratch(arena, arena_k, a, cap):
    """The result rows from word a on, and their t column in the keys' type."""
    size = (cap + 2) * WIDTH
    return arena[a:a + size].reshape((cap + 2, WIDTH)), arena_k[a:a + size].reshape((cap + 2, WIDTH))[:, T_COL]


@njit(cache=True, inline="always")
def window_views(arena, arena_k, cap):
    """(keys, x, sums, st, anchor_key, anchor_x, last_key, last_q) of a one-slot MultiStreamingEstimator of capacity
    cap, then (rows, okeys, ints, words used), as views of the arena (float64) and arena_k (it in the keys' type)."""
    words = arena.view(np.int64)
    a = WH_END
    st = words[a:a + _N_STATE].reshape((1, _N_STATE))
    ints = words[a + _N_STATE:a + _N_STATE + N_INTS]
    a += _N_STATE + N_INTS
    keys = arena_k[a:a + cap].reshape((1, cap))
    anchor_key, last_key = arena_k[a + cap:a + cap + 1], arena_k[a + cap + 1:a + cap + 2]
    a += cap + 2
    x = arena[a:a + 7 * cap].reshape((1, cap, 7))
    a += 7 * cap
    sums = arena[a:a + N_FEATURES].reshape((1, N_FEATURES))
    a += N_FEATURES
    anchor_x, last_q = arena[a:a + 7].reshape((1, 7)), arena[a + 7:a + 11].reshape((1, 4))
    a += 11
    rows, okeys = _scratch(arena, arena_k, a, cap)
    return keys, x, sums, st, anchor_key, anchor_x, last_key, last_q, rows, okeys, ints, a + (cap + 2) * WIDTH


@njit(cache=True, inline="always")
def smoother_views(arena, arena_k, cap):
    """(ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work) of a one-slot MultiSmoother of capacity cap,
    then (rows, okeys, ints, words used), as window_views."""
    words = arena.view(np.int64)
    a = SH_END
    slot_i = words[a:a + N_SLOT_I].reshape((1, N_SLOT_I))
    ints = words[a + N_SLOT_I:a + N_SLOT_I + N_INTS]
    a += N_SLOT_I + N_INTS
    has_last = words[a:a + 1].view(np.bool_)[:1]
    rkeys, last_key = arena_k[a + 1:a + 1 + cap].reshape((1, cap)), arena_k[a + 1 + cap:a + 2 + cap]
    a += cap + 2
    slot_f = arena[a:a + N_SLOT_F].reshape((1, N_SLOT_F))
    a += N_SLOT_F
    ring = arena[a:a + cap * N_RING].reshape((1, cap, N_RING))
    a += cap * N_RING
    ctab = arena[a:a + (cap + 1) * _C_WIDTH].reshape((1, cap + 1, _C_WIDTH))
    a += (cap + 1) * _C_WIDTH
    work = arena[a:a + N_WORK * N * N].reshape((N_WORK, N, N))
    a += N_WORK * N * N
    rows, okeys = _scratch(arena, arena_k, a, cap)
    return ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work, rows, okeys, ints, a + (cap + 2) * WIDTH


@njit(cache=True, inline="always")
def _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys):
    """The pose as the kernels' one-sample inputs, in the scratch's last row: (t, p, q) views."""
    r = rows.shape[0] - 1
    okeys[r] = key
    rows[r, P_COL], rows[r, P_COL + 1], rows[r, P_COL + 2] = px, py, pz
    rows[r, Q_COL], rows[r, Q_COL + 1], rows[r, Q_COL + 2], rows[r, Q_COL + 3] = qw, qx, qy, qz
    return okeys[r:r + 1], rows[r:r + 1, P_COL:P_COL + 3], rows[r:r + 1, Q_COL:Q_COL + 4]


@hot
def window_one(key, px, py, pz, qw, qx, qy, qz, o, arena):
    """Push one pose (t float seconds), estimates from result row o on; returns the rows now filled, or -1 - that
    for a full buffer (grow the engine, then call again from there). The pose's rejection code is left in
    ints[CODE]."""
    return _window_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena)


@hot
def window_one_ns(key, px, py, pz, qw, qx, qy, qz, o, arena):
    """window_one of a pose whose t is int64 ns: the arena's key-typed words are int64."""
    return _window_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena.view(np.int64))


@njit(cache=True, inline="always")
def _window_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena_k):
    words = arena.view(np.int64)
    cap = words[WH_CAP]
    keys, x, sums, st, anchor_key, anchor_x, last_key, last_q, rows, okeys, ints, _ = window_views(arena, arena_k, cap)
    t1, p1, q1 = _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys)
    win = (arena_k[WH_BACK], arena_k[WH_FWD], arena[WH_REL], arena_k[WH_RES],
           words[WH_BACK_N], words[WH_FWD_N], words[WH_NARROW_N], words[WH_REANCHOR_N])
    h = arena[WH_H]
    end = cap + 1
    m, done = _window_push(ints[0:1], t1, p1, q1, ints[2:3], 0, keys, x, sums, st, anchor_key, anchor_x, last_key,
                           last_q, arena[WH_UNIT], win, arena_k[WH_GAP], arena_k[WH_REANCHOR_AFTER], h, arena[WH_TOL],
                           words[WH_CENTERED] != 0, False, ints[1:2], rows[o:end, _SLOT], okeys[o:end],
                           rows[o:end, P_COL:N_COL], rows[o:end, _SUMS:_DELTA], rows[o:end, _DELTA], rows[o:end, N_COL])
    m += o
    if done == 0:
        return -1 - m
    if m:
        solve_windows(rows[:m, _SUMS:_DELTA], rows[:m, _DELTA], rows[:m, Q_COL:N_COL], h, words[WH_MIN_SAMPLES],
                      rows[:m, :P_COL])
    return m


@hot
def smoother_one(key, px, py, pz, qw, qx, qy, qz, o, arena):
    """window_one for the smoother, whose kernel writes the result rows itself."""
    return _smoother_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena)


@hot
def smoother_one_ns(key, px, py, pz, qw, qx, qy, qz, o, arena):
    return _smoother_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena.view(np.int64))


@njit(cache=True, inline="always")
def _smoother_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena_k):
    words = arena.view(np.int64)
    cap = words[SH_CAP]
    ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work, rows, okeys, ints, _ = smoother_views(arena, arena_k, cap)
    t1, p1, q1 = _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys)
    end = cap + 1
    o, done = _smoother_push(ints[0:1], t1, p1, q1, ints[2:3], 0, ring, rkeys, slot_f, slot_i, ctab, last_key,
                             has_last, arena[SH_UNIT], arena_k[SH_LAGS:SH_END], arena_k[SH_GAP], arena[SH_REL], arena_k[SH_RES],
                             arena[SH_TP], arena[SH_TO], arena[SH_TAU], words[SH_MIN_N], arena[SH_TOL], False,
                             ints[1:2], rows[:end, _SLOT], okeys[:end], rows[:end, N_COL], rows[:end, :N_COL], o, work)
    return o if done else -1 - o
