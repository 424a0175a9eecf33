"""StreamingEstimator.push's path: one pose, one compiled call, into buffers kept from push to push.

A push of one pose does O(1) work in the kernels (~1-2 µs), so the generic
path's Python around them (converting inputs to arrays, allocating outputs,
building Estimates) cost ten times that. Here one njit entry per method
takes the pose as eight numbers, runs the same kernel as
MultiStreamingEstimator.push / MultiSmoother.push on it (so the results are
the same to the bit) and leaves result rows (rowview's layout) in a buffer
the engine keeps; the window method's entry also solves its windows.

Every array argument of a compiled call costs its unboxing (~0.1 µs), so a
one-body engine keeps its whole state in one "arena" of 8-byte words, each
of its arrays a view of its region (int64 and bool regions through a view
of the words), and the entry takes the arena and carves the same views.
The generic push, gap and flush run on those views too, so both paths share
one state.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .multistream import _N_STATE, MultiStreamingEstimator
from .multistream import _push as _window_push
from .regression import N_FEATURES, solve_windows
from .rowview import N_COL, P_COL, Q_COL, ROW, T_COL
from .smoother import TAU, MultiSmoother
from .smoother import _push as _smoother_push
from .smoother_kernel import N_RING, N_SLOT_F, N_SLOT_I, N_WORK
from .smoother_model import N
from .timebase import span
from .validation import QUAT_NORM_TOLERANCE

# scratch columns after a result row: the window sums and the target's local time (window method), the slot of
# each estimate (always 0). One push fills at most cap + 1 rows (a gap closing every buffered pose, then the
# new one's); a row more takes the pose in.
_SUMS = ROW
_DELTA = _SUMS + N_FEATURES
_SLOT = _DELTA + 1
_WIDTH = _SLOT + 1
_N_INTS = 3  # the pose's slot (0), its rejection code, its valid flag (1)
_CODE = 1
_C_WIDTH = 4 * N + 1  # the smoother's ctab


_FLOAT_TIMES = frozenset({float, np.float64, np.float32, np.float16})
_INT_TIMES = frozenset({int, np.int64, np.int32, np.int16, np.int8, np.uint64, np.uint32, np.uint16, np.uint8})
_INT64 = (-(2**63), 2**63 - 1)
_SEQUENCES = frozenset({list, tuple})


def pose_numbers(t, p, q, ns: bool, xyzw: bool):
    """(key, px, py, pz, qw, qx, qy, qz) of a pose of the stream's time type whose p and q are flat sequences of
    3 and 4 numbers; None for anything else, which the generic path checks (and names what is wrong)."""
    if ns:
        if type(t) not in _INT_TIMES or not _INT64[0] <= t <= _INT64[1]:
            return None
        key = int(t)
    elif type(t) in _FLOAT_TIMES:
        key = float(t)
    else:
        return None
    if type(p) is np.ndarray:
        p = p.tolist()
    elif type(p) not in _SEQUENCES:
        return None
    if type(q) is np.ndarray:
        q = q.tolist()
    elif type(q) not in _SEQUENCES:
        return None
    try:
        px, py, pz = p
        a, b, c, d = q
        if xyzw:
            return key, float(px), float(py), float(pz), float(d), float(a), float(b), float(c)
        return key, float(px), float(py), float(pz), float(a), float(b), float(c), float(d)
    except (TypeError, ValueError, OverflowError):  # nested, too short or long, not numbers
        return None


@njit(cache=True)
def _scratch(arena, arena_k, a, cap):
    """The result rows from word a on, and their t column in the keys' type."""
    size = (cap + 2) * _WIDTH
    return arena[a:a + size].reshape((cap + 2, _WIDTH)), arena_k[a:a + size].reshape((cap + 2, _WIDTH))[:, T_COL]


@njit(cache=True)
def window_views(arena, arena_k, cap):
    """(keys, x, pre, st, anchor_key, anchor_x, last_key, last_q) of a one-slot MultiStreamingEstimator of capacity
    cap, then (rows, okeys, ints, words used), as views of the arena (float64) and arena_k (it in the keys' type)."""
    words = arena.view(np.int64)
    st = words[:_N_STATE].reshape((1, _N_STATE))
    ints = words[_N_STATE:_N_STATE + _N_INTS]
    a = _N_STATE + _N_INTS
    keys = arena_k[a:a + cap].reshape((1, cap))
    anchor_key, last_key = arena_k[a + cap:a + cap + 1], arena_k[a + cap + 1:a + cap + 2]
    a += cap + 2
    x = arena[a:a + 7 * cap].reshape((1, cap, 7))
    a += 7 * cap
    pre = arena[a:a + (cap + 1) * N_FEATURES].reshape((1, cap + 1, N_FEATURES))
    a += (cap + 1) * N_FEATURES
    anchor_x, last_q = arena[a:a + 7].reshape((1, 7)), arena[a + 7:a + 11].reshape((1, 4))
    a += 11
    rows, okeys = _scratch(arena, arena_k, a, cap)
    return keys, x, pre, st, anchor_key, anchor_x, last_key, last_q, rows, okeys, ints, a + (cap + 2) * _WIDTH


@njit(cache=True)
def smoother_views(arena, arena_k, cap):
    """(ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work) of a one-slot MultiSmoother of capacity cap,
    then (rows, okeys, ints, words used), as window_views."""
    words = arena.view(np.int64)
    slot_i = words[:N_SLOT_I].reshape((1, N_SLOT_I))
    ints = words[N_SLOT_I:N_SLOT_I + _N_INTS]
    a = N_SLOT_I + _N_INTS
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
    return ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work, rows, okeys, ints, a + (cap + 2) * _WIDTH


@njit(cache=True)
def _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys):
    """The pose as the kernels' one-sample inputs, in the scratch's last row: (t, p, q) views."""
    r = rows.shape[0] - 1
    okeys[r] = key
    rows[r, P_COL], rows[r, P_COL + 1], rows[r, P_COL + 2] = px, py, pz
    rows[r, Q_COL], rows[r, Q_COL + 1], rows[r, Q_COL + 2], rows[r, Q_COL + 3] = qw, qx, qy, qz
    return okeys[r:r + 1], rows[r:r + 1, P_COL:P_COL + 3], rows[r:r + 1, Q_COL:Q_COL + 4]


@njit(cache=True)
def _window_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena_k, cap, unit, win, gap, reanchor_after, h, tol,
                centered, min_samples):
    """Push one pose, estimates from result row o on; returns the rows now filled, or -1 - that for a full
    buffer (grow the engine, then call again from there). The pose's rejection code is left in ints[_CODE]."""
    keys, x, pre, st, anchor_key, anchor_x, last_key, last_q, rows, okeys, ints, _ = window_views(arena, arena_k, cap)
    t1, p1, q1 = _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys)
    end = cap + 1
    m, done = _window_push(ints[0:1], t1, p1, q1, ints[2:3], 0, keys, x, pre, st, anchor_key, anchor_x, last_key,
                           last_q, unit, win, gap, reanchor_after, h, tol, centered, False, ints[1:2],
                           rows[o:end, _SLOT], okeys[o:end], rows[o:end, P_COL:N_COL], rows[o:end, _SUMS:_DELTA],
                           rows[o:end, _DELTA], rows[o:end, N_COL])
    m += o
    if done == 0:
        return -1 - m
    if m:
        solve_windows(rows[:m, _SUMS:_DELTA], rows[:m, _DELTA], rows[:m, Q_COL:N_COL], h, min_samples, rows[:m, :P_COL])
    return m


@njit(cache=True)
def _smoother_one(key, px, py, pz, qw, qx, qy, qz, o, arena, arena_k, cap, unit, lag, gap, rel, res, tp, to, tau,
                  min_n, tol):
    """_window_one for the smoother, whose kernel writes the result rows itself."""
    ring, rkeys, slot_f, slot_i, ctab, last_key, has_last, work, rows, okeys, ints, _ = smoother_views(arena, arena_k, cap)
    t1, p1, q1 = _pose_in(key, px, py, pz, qw, qx, qy, qz, rows, okeys)
    end = cap + 1
    o, done = _smoother_push(ints[0:1], t1, p1, q1, ints[2:3], 0, ring, rkeys, slot_f, slot_i, ctab, last_key,
                             has_last, unit, lag, gap, rel, res, tp, to, tau, min_n, tol, False, ints[1:2],
                             rows[:end, _SLOT], okeys[:end], rows[:end, N_COL], rows[:end, :N_COL], o, work)
    return o if done else -1 - o


class _OnePose:
    """What both one-body engines add to their base: the arena, and push_one over it."""

    def _pack(self) -> None:
        """Move the state (and any result rows) into a new arena sized for the current capacity."""
        cap = self._capacity()
        kd = self._key_dtype()
        arena = np.zeros(self._words(cap))
        arena_k = arena if kd == np.float64 else arena.view(kd)
        *views, used = self._views(arena, arena_k, cap)
        assert used == len(arena), "_words and the views disagree on the layout"
        for name, view in zip(self._STATE + ("_rows", "_okeys", "_ints"), views):
            old = getattr(self, name)
            view[tuple(slice(0, s) for s in old.shape)] = old  # the scratch grows: it keeps the rows it has
            setattr(self, name, view)
        self._cap = cap
        self._call_args = (arena, arena_k, cap) + self._params()

    def push_one(self, key, px, py, pz, qw, qx, qy, qz) -> np.ndarray | None:
        """Push one pose (numbers, q in wxyz); returns the result rows it gave (a copy: the buffer is the next
        push's), or None for none; for a rejected pose too, whose code() is then its rejection code."""
        filled = self._kernel(key, px, py, pz, qw, qx, qy, qz, 0, *self._call_args)
        while filled < 0:  # a full buffer: grow it (keeping the rows filled) and go on from there
            self._grow()
            filled = self._kernel(key, px, py, pz, qw, qx, qy, qz, -1 - filled, *self._call_args)
        return self._rows[:filled, :ROW].copy() if filled else None

    def code(self) -> int:
        return int(self._ints[_CODE])

    def _grow(self) -> None:
        super()._grow()
        self._pack()

    def add_slots(self, count: int) -> None:
        raise NotImplementedError("a one-body engine has one slot")

    def __getstate__(self):
        return self.__dict__.copy()

    def __setstate__(self, state):  # a copy's views are copies: tie them to an arena again
        self.__dict__.update(state)
        self._pack()


_NO_SCRATCH = {"_rows": np.zeros((0, _WIDTH)), "_ints": np.array([0, 0, 1], np.int64)}


class OneBodyWindow(_OnePose, MultiStreamingEstimator):
    """A one-body MultiStreamingEstimator with push_one."""

    _kernel = staticmethod(_window_one)
    _views = staticmethod(window_views)
    _STATE = ("_keys", "_x", "_pre", "_st", "_anchor_key", "_anchor_x", "_last_key", "_last_q")

    def __init__(self, **kw):
        super().__init__(1, **kw)
        self.__dict__.update(_NO_SCRATCH, _okeys=np.zeros(0, self._key_dtype()))
        self._pack()

    def _key_dtype(self):
        return self._keys.dtype

    def _capacity(self) -> int:
        return self._keys.shape[1]

    @staticmethod
    def _words(cap: int) -> int:
        return _N_STATE + _N_INTS + cap + 2 + 7 * cap + (cap + 1) * N_FEATURES + 11 + (cap + 2) * _WIDTH

    def _params(self) -> tuple:
        return (self._unit, self._win, self._gap, self._reanchor_after, self._h, QUAT_NORM_TOLERANCE,
                self.mode == "centered", self.min_samples)


class OneBodySmoother(_OnePose, MultiSmoother):
    """A one-body MultiSmoother with push_one."""

    _kernel = staticmethod(_smoother_one)
    _views = staticmethod(smoother_views)
    _STATE = ("_ring", "_rkeys", "_slot_f", "_slot_i", "_ctab", "_last_key", "_has_last", "_work")

    def __init__(self, **kw):
        super().__init__(1, **kw)
        self.__dict__.update(_NO_SCRATCH, _okeys=np.zeros(0, self._key_dtype()))
        self._pack()

    def _key_dtype(self):
        return self._kd

    def _capacity(self) -> int:
        return self._ring.shape[1]

    @staticmethod
    def _words(cap: int) -> int:
        return N_SLOT_I + _N_INTS + cap + 2 + N_SLOT_F + cap * N_RING + (cap + 1) * _C_WIDTH + N_WORK * N * N + (cap + 2) * _WIDTH

    def _params(self) -> tuple:
        cfg = self.settings
        return (1e-9 if self.ns else 1.0, span(cfg.lag, self.ns), span(cfg.max_gap, self.ns), self._rel, self._res,
                cfg.position, cfg.orientation, TAU, cfg.min_samples, QUAT_NORM_TOLERANCE)
