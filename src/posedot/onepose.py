"""StreamingEstimator.push's path: one pose, one compiled call, into buffers kept from push to push.

A push of one pose does O(1) work in the kernels (~1-2 µs), so the generic
path's Python around them (converting inputs to arrays, allocating outputs,
building Estimates) cost ten times that. Here the pose goes in as eight
numbers, a one-body engine's compiled entry (onepose_kernel) runs the same
kernel as MultiStreamingEstimator.push / MultiSmoother.push on it (so the
results are the same to the bit) and leaves result rows (rowview's layout)
in a buffer it keeps. The engine's state lives in one arena; its generic
push, gap and flush run on views of it, so both paths share one state.
"""

from __future__ import annotations

import numpy as np

from . import onepose_kernel as k
from .multistream import MultiStreamingEstimator
from .rowview import ROW
from .smoother import MultiSmoother
from .smoother_settings import TAU
from .timebase import span
from .validation import QUAT_NORM_TOLERANCE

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


class _OnePose:
    """What both one-body engines add to their base: the arena, and push_one over it."""

    def _pack(self) -> None:
        """Move the state (and any result rows) into a new arena sized for the current capacity."""
        cap = self._capacity()
        kd = self._key_dtype()
        arena = np.zeros(self._words(cap))
        arena_k = arena if kd == np.float64 else arena.view(kd)
        ints, floats, keys = self._settings_words(cap)
        i, f = len(ints), len(ints) + len(floats)
        arena.view(np.int64)[:i], arena[i:f], arena_k[f:f + len(keys)] = ints, floats, keys
        *views, used = self._views(arena, arena_k, cap)
        assert used == len(arena) and f + len(keys) == self._HEADER, "the layout's sizes disagree"
        for name, view in zip(self._STATE + ("_rows", "_okeys", "_ints"), views):
            old = getattr(self, name)
            view[tuple(slice(0, s) for s in old.shape)] = old  # the scratch grows: it keeps the rows it has
            setattr(self, name, view)
        self._arena = arena
        self._kernel = self._kernels[kd == np.int64]
        self._first_row = self._rows[:1, :ROW]  # the one a push gives most often

    def push_one(self, key, px, py, pz, qw, qx, qy, qz) -> np.ndarray | None:
        """Push one pose (numbers, q in wxyz); returns the result rows it gave (a copy: the buffer is the next
        push's), or None for none; for a rejected pose too, whose code() is then its rejection code."""
        filled = self._kernel(key, px, py, pz, qw, qx, qy, qz, 0, self._arena)
        if filled == 1:
            return self._first_row.copy()
        while filled < 0:  # a full buffer: grow it (keeping the rows filled) and go on from there
            self._grow()
            filled = self._kernel(key, px, py, pz, qw, qx, qy, qz, -1 - filled, self._arena)
        return self._rows[:filled, :ROW].copy() if filled else None

    def code(self) -> int:
        return int(self._ints[k.CODE])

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

    def _init_scratch(self) -> None:
        self._rows, self._okeys, self._ints = np.zeros((0, k.WIDTH)), np.zeros(0, self._key_dtype()), np.array([0, 0, 1])
        self._pack()


class OneBodyWindow(_OnePose, MultiStreamingEstimator):
    """A one-body MultiStreamingEstimator with push_one."""

    _kernels = (k.window_one, k.window_one_ns)  # by key type: float seconds, int64 ns
    _views = staticmethod(k.window_views)
    _words = staticmethod(k.window_words)
    _HEADER = k.WH_END
    _STATE = ("_keys", "_x", "_sums", "_st", "_anchor_key", "_anchor_x", "_last_key", "_last_q")

    def __init__(self, **kw):
        super().__init__(1, **kw)
        self._init_scratch()

    def _key_dtype(self):
        return self._keys.dtype

    def _capacity(self) -> int:
        return self._keys.shape[1]

    def _settings_words(self, cap: int):
        """(int64, float64, key-typed) settings, in the order of onepose_kernel's WH_ indices."""
        back, fwd, rel, res, back_n, fwd_n, narrow_n, reanchor_n = self._win
        return ((cap, back_n, fwd_n, narrow_n, reanchor_n, int(self.mode == "centered"), self.min_samples),
                (self._unit, rel, self._h, QUAT_NORM_TOLERANCE), (back, fwd, res, self._gap, self._reanchor_after))


class OneBodySmoother(_OnePose, MultiSmoother):
    """A one-body MultiSmoother with push_one."""

    _kernels = (k.smoother_one, k.smoother_one_ns)
    _views = staticmethod(k.smoother_views)
    _words = staticmethod(k.smoother_words)
    _HEADER = k.SH_END
    _STATE = ("_ring", "_rkeys", "_slot_f", "_slot_i", "_ctab", "_last_key", "_has_last", "_work")

    def __init__(self, **kw):
        super().__init__(1, **kw)
        self._init_scratch()

    def _key_dtype(self):
        return self._kd

    def _capacity(self) -> int:
        return self._ring.shape[1]

    def _settings_words(self, cap: int):
        """As OneBodyWindow's, in the order of the SH_ indices."""
        cfg = self.settings
        return ((cap, cfg.min_samples), (1e-9 if self.ns else 1.0, self._rel, cfg.position, cfg.orientation, TAU,
                                         QUAT_NORM_TOLERANCE), (span(cfg.max_gap, self.ns), self._res, *self._lags))
