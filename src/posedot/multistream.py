"""Streaming estimation of many bodies in one compiled pass.

`MultiStreamingEstimator` keeps, for every body slot, the same window state as
`StreamingEstimator` (buffered poses, prefix sums in a local frame, the next
target), in arrays, and processes a batch of poses of any bodies, in arrival
order, in a single numba call. That removes the per-body Python overhead that
dominates a service's cycle when many bodies each bring a few poses.
Results equal StreamingEstimator's (and so estimate()'s) on each body.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from .batch import Estimates
from .regression import N_FEATURES, N_OUT, add_features, direct_sums, is_narrow, prefix_sums, solve_windows, solve_windows_parallel
from .timebase import beyond, span
from .validation import QUAT_NORM_TOLERANCE, TIME_LIMIT, check_quat_order, problem_message, time_range_message, to_wxyz
from .windows import Window

# per-slot integer state
_START, _END, _NEXT, _LO, _HAS_ANCHOR, _HAS_LAST, _USED, _SINCE_ANCHOR = range(8)
_N_STATE = 8

#: rejection codes of push(): index into REASONS
REASONS = ("", "nonfinite_time", "non_increasing_time", "nonfinite_position", "nonfinite_quaternion", "zero_quaternion",
           "non_unit_quaternion", "time_out_of_range")
_OK, _NONFINITE_T, _NOT_INCREASING, _NONFINITE_P, _NONFINITE_Q, _ZERO_Q, _FAR_Q, _TIME_RANGE = range(8)


def rejection(code: int, t, p, q_wxyz) -> tuple[str, str]:
    """(reason, message) of a rejection code of push(), for the pose (t, p, q) it refused."""
    reason = REASONS[code]
    if reason == "non_increasing_time":
        return reason, f"timestamp {t} does not increase on the previous pose"
    if reason == "nonfinite_time":
        return reason, f"timestamp {t} is not finite"
    if reason == "time_out_of_range":
        return reason, time_range_message(t)
    q = np.asarray(q_wxyz, dtype=float)
    return reason, problem_message(reason, p, q, float(np.sqrt(q @ q)))
@njit(cache=True)
def sample_problem(key, has_last, last_key, p, q, tol) -> int:
    """The rejection code of one sample (0: none), the checks of StreamingEstimator in its order."""
    if key - key != 0:  # NaN or inf (never for int ns)
        return _NONFINITE_T
    if not -TIME_LIMIT <= key <= TIME_LIMIT:
        return _TIME_RANGE
    if has_last and not key > last_key:
        return _NOT_INCREASING
    if not (np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])):
        return _NONFINITE_P
    if not (np.isfinite(q[0]) and np.isfinite(q[1]) and np.isfinite(q[2]) and np.isfinite(q[3])):
        return _NONFINITE_Q
    nn = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if nn == 0:
        return _ZERO_Q
    if not abs(nn - 1.0) <= tol:
        return _FAR_Q
    return _OK


PARALLEL_ROWS = 1024  # estimates in one push from which the window solves run on all threads


@njit(cache=True)
def _emit(b, i, hi, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m):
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
    if is_narrow(kb, unit, lo, hi, h, narrow_n):
        direct_sums(kb, unit, x[b], lo, hi, i, 1.0 / h, o_sums[m])
        o_delta[m] = 0.0
    else:
        for f in range(N_FEATURES):
            o_sums[m, f] = pre[b, hi, f] - pre[b, lo, f]
        o_delta[m] = (kb[i] - anchor_key[b]) * unit / h
    o_body[m] = b
    o_key[m] = kb[i]
    for c in range(7):
        o_x[m, c] = x[b, i, c]
    o_n[m] = hi - lo
    return m + 1


@njit(cache=True)
def _close(b, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m):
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
        m = _emit(b, i, hi, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
    st[b, _START] = 0
    st[b, _END] = 0
    st[b, _NEXT] = 0
    st[b, _LO] = 0
    st[b, _HAS_ANCHOR] = 0
    return m


@njit(cache=True)
def _push(slots, t, p, q, valid, first, keys, x, pre, st, anchor_key, anchor_x, last_key, last_q,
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
    y = np.empty(7)
    m = 0
    if flush_all:
        for b in range(st.shape[0]):
            if st[b, _USED] and st[b, _END] > st[b, _NEXT]:
                m = _close(b, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            st[b, _START] = st[b, _END] = st[b, _NEXT] = st[b, _LO] = st[b, _HAS_ANCHOR] = 0
        return m, len(slots)
    for s in range(first, len(slots)):
        b = slots[s]
        key = t[s]
        if not valid[s]:  # tracking lost: a gap
            if st[b, _END] > st[b, _NEXT]:
                m = _close(b, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            else:
                st[b, _START] = st[b, _END] = st[b, _NEXT] = st[b, _LO] = st[b, _HAS_ANCHOR] = 0
            codes[s] = _OK
            continue
        code = sample_problem(key, st[b, _HAS_LAST], last_key[b], p[s], q[s], tol)
        if code != _OK:
            codes[s] = code
            continue
        # room for one more sample in slot b
        start, end = st[b, _START], st[b, _END]
        if end == cap:
            live = end - start
            if live == cap:
                return m, s  # grow and call again
            for j in range(live):
                keys[b, j] = keys[b, start + j]
                for c in range(7):
                    x[b, j, c] = x[b, start + j, c]
            for j in range(live + 1):
                for f in range(N_FEATURES):
                    pre[b, j, f] = pre[b, start + j, f]
            st[b, _END] = live
            st[b, _NEXT] -= start
            st[b, _LO] -= start
            st[b, _START] = 0
        codes[s] = _OK
        nn = np.sqrt(q[s, 0] * q[s, 0] + q[s, 1] * q[s, 1] + q[s, 2] * q[s, 2] + q[s, 3] * q[s, 3])
        sign = 1.0
        if st[b, _HAS_LAST]:
            dot = 0.0
            for c in range(4):
                dot += q[s, c] / nn * last_q[b, c]
            if dot < 0:
                sign = -1.0
        if st[b, _END] > st[b, _START] and key - last_key[b] > gap:
            m = _close(b, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
        last_key[b] = key
        st[b, _HAS_LAST] = 1
        st[b, _USED] = 1
        for c in range(4):
            last_q[b, c] = sign * q[s, c] / nn
        if centered and fwd_n < 0:
            while st[b, _NEXT] < st[b, _END] and beyond(key, keys[b, st[b, _NEXT]], fwd, rel, res):
                m = _emit(b, st[b, _NEXT], st[b, _END], keys, x, pre, st, anchor_key, unit, win, h,
                          o_body, o_key, o_x, o_sums, o_delta, o_n, m)
                st[b, _NEXT] += 1
        j = st[b, _END]
        keys[b, j] = key
        for c in range(3):
            x[b, j, c] = p[s, c]
        for c in range(4):
            x[b, j, 3 + c] = last_q[b, c]
        st[b, _END] = j + 1
        st[b, _SINCE_ANCHOR] += 1
        if reanchor_n > 0:
            stale = st[b, _SINCE_ANCHOR] > reanchor_n
        else:
            stale = key - anchor_key[b] > reanchor_after
        if not st[b, _HAS_ANCHOR] or stale:
            st[b, _SINCE_ANCHOR] = 0
            anchor_key[b] = key
            for c in range(7):
                anchor_x[b, c] = x[b, j, c]
            st[b, _HAS_ANCHOR] = 1
            s0 = st[b, _START]
            for f in range(N_FEATURES):
                pre[b, s0, f] = 0.0
            prefix_sums(keys[b], unit, x[b], s0, j + 1, anchor_key[b], anchor_x[b], inv_h, pre[b, s0:])
        else:
            for f in range(N_FEATURES):
                pre[b, j + 1, f] = pre[b, j, f]
            for c in range(7):
                y[c] = x[b, j, c] - anchor_x[b, c]
            add_features((key - anchor_key[b]) * unit * inv_h, y, 1.0, pre[b, j + 1])
        if centered and fwd_n >= 0:  # a sample window is complete with its fwd_n-th sample
            while st[b, _END] - 1 - st[b, _NEXT] >= fwd_n:
                i = st[b, _NEXT]
                m = _emit(b, i, i + fwd_n + 1, keys, x, pre, st, anchor_key, unit, win, h,
                          o_body, o_key, o_x, o_sums, o_delta, o_n, m)
                st[b, _NEXT] += 1
        if not centered:
            m = _emit(b, j, j + 1, keys, x, pre, st, anchor_key, unit, win, h, o_body, o_key, o_x, o_sums, o_delta, o_n, m)
            st[b, _NEXT] = j + 1
        st[b, _START] = min(st[b, _LO], st[b, _NEXT])
    return m, len(slots)


class MultiStreamingEstimator:
    """StreamingEstimator for many bodies at once, all with the same settings and time type.

    Bodies are integer slots 0..slots-1. push() takes poses of any bodies in
    arrival order and returns the estimates that became complete, with the
    slot of each, and a rejection code per pose (see REASONS; 0 accepted).
    """

    def __init__(self, slots: int, window: float | None = None, mode: str = "centered", *, ns: bool = False,
                 window_samples: int | None = None, quat_order: str = "wxyz", max_gap: float | None = None,
                 min_samples: int = 3, capacity: int = 256):
        win = Window.of(window, mode, max_gap, min_samples, window_samples)
        check_quat_order(quat_order)
        self.window, self.window_samples, self.max_gap = win.seconds, win.samples, win.max_gap
        self.mode, self.ns, self.quat_order, self.min_samples = mode, ns, quat_order, min_samples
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
        self._pre = np.zeros((slots, capacity + 1, N_FEATURES))
        self._st = np.zeros((slots, _N_STATE), dtype=np.int64)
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
        self._keys, self._x, self._pre, self._st = map(grow, (self._keys, self._x, self._pre, self._st))
        self._anchor_key, self._anchor_x, self._last_key, self._last_q = map(grow, (self._anchor_key, self._anchor_x, self._last_key, self._last_q))

    def _grow(self) -> None:
        cap = self._keys.shape[1]
        self._keys = np.concatenate([self._keys, np.zeros_like(self._keys)], axis=1)
        self._x = np.concatenate([self._x, np.zeros_like(self._x)], axis=1)
        self._pre = np.concatenate([self._pre, np.zeros((self.slots, cap, N_FEATURES))], axis=1)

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
                slots, t, p, q, valid, first, self._keys, self._x, self._pre, self._st, self._anchor_key, self._anchor_x,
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
        if len(key) >= PARALLEL_ROWS:  # big cycles (frames of many bodies): every core
            solve_windows_parallel(sums, delta, np.ascontiguousarray(xx[:, 3:]), self._h, self.min_samples, rows, numba.get_num_threads())
        elif len(key):
            solve_windows(sums, delta, np.ascontiguousarray(xx[:, 3:]), self._h, self.min_samples, rows)
        est = Estimates.from_rows(key, xx[:, :3], xx[:, 3:], rows, count, self.window, self.mode, self.window_samples)
        return body, est, codes
