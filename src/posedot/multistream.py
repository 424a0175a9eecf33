"""Streaming estimation of many bodies in one compiled pass.

`MultiStreamingEstimator` keeps, for every body slot, the same window state as
`StreamingEstimator` (buffered poses, a running window's sums in a local frame, the next
target: posedot.window_stream), in arrays, and processes a batch of poses of any bodies, in arrival
order, in a single numba call. That removes the per-body Python overhead that
dominates a service's cycle when many bodies each bring a few poses.
Results equal StreamingEstimator's (and so estimate()'s) on each body.
"""

from __future__ import annotations

import numba
import numpy as np

from .batch import Estimates
from .layout import N_FEATURES, N_OUT
from .samples import REASONS, rejection, sample_problem  # noqa: F401  (the codes push() returns, and their messages)
from .solve import solve_windows, solve_windows_parallel
from .timebase import span
from .validation import QUAT_NORM_TOLERANCE, check_quat_order, to_wxyz
from .window_stream import _END, _NEXT, N_STATE, _push
from .windows import Window

PARALLEL_ROWS = 1024  # estimates in one push from which the window solves run on all threads


class MultiStreamingEstimator:
    """StreamingEstimator for many bodies at once, all with the same settings and time type.

    Bodies are integer slots 0..slots-1. push() takes poses of any bodies in
    arrival order and returns the estimates that became complete, with the
    slot of each, and a rejection code per pose (see REASONS; 0 accepted).
    parallel: a push of PARALLEL_ROWS estimates or more solves them on all of
    numba's threads; False keeps every solve on the caller's thread (a service
    sharing its cores, where the pool's idle workers spin on them).
    """

    def __init__(self, slots: int, window: float | None = None, mode: str = "centered", *, ns: bool = False,
                 window_samples: int | None = None, quat_order: str = "wxyz", max_gap: float | None = None,
                 min_samples: int = 3, capacity: int = 256, parallel: bool = True):
        win = Window.of(window, mode, max_gap, min_samples, window_samples)
        check_quat_order(quat_order)
        self.window, self.window_samples, self.max_gap = win.seconds, win.samples, win.max_gap
        self.mode, self.ns, self.quat_order, self.min_samples = mode, ns, quat_order, min_samples
        self.parallel = parallel
        self._h = win.scale
        self._unit = 1e-9 if ns else 1.0
        back_n, fwd_n, narrow_n = win.counts()
        reanchor_n = win.block() if win.by_count else -1
        self._win = (*win.reach(ns), back_n, fwd_n, narrow_n, reanchor_n)
        self._gap = span(self.max_gap, ns)
        self._reanchor_after = span(0.0 if win.by_count else win.block(), ns)
        kd = np.int64 if ns else np.float64
        self._keys = np.zeros((slots, capacity), dtype=kd)
        self._x = np.zeros((slots, capacity, 7))
        self._sums = np.zeros((slots, N_FEATURES))  # each slot's running window (window_stream)
        self._st = np.zeros((slots, N_STATE), dtype=np.int64)
        self._anchor_key = np.zeros(slots, dtype=kd)
        self._anchor_x = np.zeros((slots, 7))
        self._last_key = np.zeros(slots, dtype=kd)
        self._last_q = np.zeros((slots, 4))

    @property
    def slots(self) -> int:
        return self._st.shape[0]

    def pending(self, slot: int) -> int:
        return int(self._st[slot, _END] - self._st[slot, _NEXT])

    def reset_slot(self, slot: int) -> None:
        """Forget a slot's stream (its pending estimates too: flush them first with a gap), for a new body."""
        self._st[slot] = 0
        self._anchor_key[slot] = 0
        self._last_key[slot] = 0

    def add_slots(self, count: int) -> None:
        grow = lambda a: np.concatenate([a, np.zeros((count,) + a.shape[1:], dtype=a.dtype)])  # noqa: E731
        self._keys, self._x, self._sums, self._st = map(grow, (self._keys, self._x, self._sums, self._st))
        self._anchor_key, self._anchor_x, self._last_key, self._last_q = map(grow, (self._anchor_key, self._anchor_x, self._last_key, self._last_q))

    def _grow(self) -> None:
        self._keys = np.concatenate([self._keys, np.zeros_like(self._keys)], axis=1)
        self._x = np.concatenate([self._x, np.zeros_like(self._x)], axis=1)

    def push(self, slots, t, p, q, valid=None):
        """Poses (slot, t, p, q[, valid]) in arrival order -> (slot per estimate, Estimates, codes per pose)."""
        slots = np.ascontiguousarray(slots, dtype=np.int64)
        n = len(slots)
        kd = np.int64 if self.ns else np.float64
        t = np.ascontiguousarray(t, dtype=kd)
        p = np.ascontiguousarray(p, dtype=np.float64).reshape(n, 3)
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(n, 4)
        if self.quat_order == "xyzw":
            q = np.ascontiguousarray(to_wxyz(q, "xyzw"))
        valid = np.ones(n, dtype=np.bool_) if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
        return self._run(slots, t, p, q, valid, flush_all=False)

    def flush(self):
        """End of all streams: every pending estimate, as push() returns them."""
        kd = np.int64 if self.ns else np.float64
        return self._run(np.zeros(0, np.int64), np.zeros(0, kd), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, np.bool_), flush_all=True)

    def _run(self, slots, t, p, q, valid, flush_all):
        n = len(slots)
        codes = np.zeros(n, dtype=np.int64)
        parts = []
        first = 0
        while True:
            room = n - first + int((self._st[:, _END] - self._st[:, _NEXT]).sum()) + 1
            o_body = np.empty(room, np.int64)
            o_key = np.empty(room, self._keys.dtype)
            o_x = np.empty((room, 7))
            o_sums = np.empty((room, N_FEATURES))
            o_delta = np.empty(room)
            o_n = np.empty(room, np.int64)
            m, first = _push(
                slots, t, p, q, valid, first, self._keys, self._x, self._sums, self._st, self._anchor_key, self._anchor_x,
                self._last_key, self._last_q, self._unit, self._win, self._gap, self._reanchor_after, self._h,
                QUAT_NORM_TOLERANCE, self.mode == "centered", flush_all, codes, o_body, o_key, o_x, o_sums, o_delta, o_n,
            )
            parts.append((o_body[:m], o_key[:m], o_x[:m], o_sums[:m], o_delta[:m], o_n[:m]))
            if first >= n:
                break
            self._grow()
        if len(parts) == 1:
            body, key, xx, sums, delta, count = parts[0]
        else:
            body, key, xx, sums, delta, count = (np.concatenate(c) for c in zip(*parts))
        rows = np.empty((len(key), N_OUT))
        if self.parallel and len(key) >= PARALLEL_ROWS:  # big cycles (frames of many bodies): every core
            solve_windows_parallel(sums, delta, np.ascontiguousarray(xx[:, 3:]), self._h, self.min_samples, rows, numba.get_num_threads())
        elif len(key):
            solve_windows(sums, delta, np.ascontiguousarray(xx[:, 3:]), self._h, self.min_samples, rows)
        est = Estimates.from_rows(key, xx[:, :3], xx[:, 3:], rows, count, self.window, self.mode, self.window_samples)
        return body, est, codes
