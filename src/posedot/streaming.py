"""Streaming estimation: one pose at a time, O(1) amortised per pose."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .batch import Estimates, check_settings, window_reach
from .errors import InvalidPose
from .regression import N_FEATURES, N_OUT, direct_sums, is_narrow, prefix_sums, solve_windows
from .timebase import span
from .validation import QUAT_NORM_TOLERANCE, check_quat_order


@dataclass(frozen=True)
class Rejection:
    """A pose the estimator refused; the estimator is as if it was never pushed."""

    index: int  # position of the sample among all samples pushed so far
    t: object
    reason: str  # machine-readable code, e.g. "non_increasing_time"
    message: str

    def __str__(self) -> str:
        return f"sample {self.index} (t={self.t}): {self.message}"


@dataclass
class StreamUpdate:
    """What one push produced: the estimates that became complete, and any rejections."""

    estimates: Estimates
    rejected: list[Rejection] = field(default_factory=list)


class StreamingEstimator:
    """Sliding-window estimator fed pose by pose.

    Same settings and same results as :func:`posedot.estimate` on the same
    poses. In "centered" mode pose i's estimate is emitted once a pose more
    than window/2 later arrives (or at a gap, or at flush); in "causal" mode
    each push emits its own pose's estimate at once.

    The window sums are prefix sums in a local time frame (anchor and scale);
    the anchor moves to the newest pose every 2 windows and the sums of the
    buffered window are then recomputed exactly, so rounding never
    accumulates: O(window) once per window, O(1) amortised per pose.
    """

    def __init__(
        self,
        window: float = 0.1,
        mode: str = "centered",
        *,
        quat_order: str = "wxyz",
        max_gap: float | None = None,
        min_samples: int = 3,
    ):
        self.max_gap = check_settings(window, mode, max_gap, min_samples)
        check_quat_order(quat_order)
        self.window = float(window)
        self.mode = mode
        self.quat_order = quat_order
        self.min_samples = min_samples
        self._h = self.window / 2
        self._ns: bool | None = None  # fixed by the first accepted pose
        self._count = 0  # samples pushed, accepted or not
        self._last_key = None  # of the last accepted pose, across gaps
        self._last_q = None
        self._cap = 0
        self._reset_buffer()

    # -- buffer ---------------------------------------------------------------
    def _reset_buffer(self) -> None:
        self._start = 0  # first buffered sample still needed
        self._end = 0
        self._next = 0  # next target to emit (centered)
        self._lo = 0  # window start of that target
        self._anchor_key = None
        self._anchor_x = None

    def _ensure_capacity(self) -> None:
        if self._end < self._cap:
            return
        keep = self._start
        live = self._end - keep
        cap = max(64, 2 * live + 16)
        keys = np.empty(cap, dtype=np.int64 if self._ns else np.float64)
        x = np.empty((cap, 7))
        pre = np.empty((cap + 1, N_FEATURES))
        if live:
            keys[:live] = self._keys[keep : self._end]
            x[:live] = self._x[keep : self._end]
            pre[: live + 1] = self._pre[keep : self._end + 1]
        self._keys, self._x, self._pre, self._cap = keys, x, pre, cap
        self._start, self._end = 0, live
        self._next -= keep
        self._lo -= keep

    def _reanchor(self) -> None:
        """Move the local frame to the newest pose; recompute the buffered sums exactly."""
        s, e = self._start, self._end
        self._anchor_key = self._keys[e - 1]
        self._anchor_x = self._x[e - 1].copy()
        self._pre[s] = 0.0
        prefix_sums(self._keys, self._unit, self._x, s, e, self._anchor_key, self._anchor_x, 1 / self._h, self._pre[s:])

    # -- public API -------------------------------------------------------------
    def push(self, t, p, q) -> StreamUpdate:
        """Add one pose; return the estimates that became complete."""
        return self.push_many([t], [p], [q])

    def push_many(self, t, p, q) -> StreamUpdate:
        """Add poses in time order; same result as pushing them one by one."""
        emitted: list[tuple] = []
        rejected: list[Rejection] = []
        n = len(t)
        if len(p) != n or len(q) != n:
            raise ValueError(f"t, p and q must have the same length, got {len(t)}, {len(p)}, {len(q)}")
        for k in range(n):
            index = self._count
            self._count += 1
            try:
                key, pv, qv = self._check(t[k], p[k], q[k])
            except InvalidPose as exc:
                rejected.append(Rejection(index, _plain(t[k]), exc.reason, str(exc)))
                continue
            self._accept(key, pv, qv, emitted)
        return StreamUpdate(self._finish(emitted), rejected)

    def gap(self) -> Estimates:
        """Tracking was lost: no window will span this point. Returns the estimates it completes."""
        emitted: list[tuple] = []
        self._close_segment(emitted)
        return self._finish(emitted)

    def flush(self) -> Estimates:
        """End of stream: emit every pending estimate (with the windows they have)."""
        return self.gap()

    @property
    def pending(self) -> int:
        """Poses received whose estimate is not yet emitted."""
        return self._end - self._next

    # -- internals ------------------------------------------------------------
    def _check(self, t, p, q):
        if isinstance(t, (bool, np.bool_)):
            raise InvalidPose("time_type", "t must be float seconds or integer nanoseconds, got bool")
        if isinstance(t, (int, np.integer)):
            ns = True
            key = int(t)
            if not -(2**63) <= key < 2**63:
                raise InvalidPose("time_type", f"integer timestamp {t} does not fit int64 nanoseconds")
        elif isinstance(t, (float, np.floating)):
            ns = False
            key = float(t)
            if not math.isfinite(key):
                raise InvalidPose("nonfinite_time", f"timestamp {t} is not finite")
        else:
            raise InvalidPose("time_type", f"t must be float seconds or integer nanoseconds, got {type(t).__name__}")
        if self._ns is not None and ns != self._ns:
            unit = "integer nanoseconds" if self._ns else "float seconds"
            raise InvalidPose("time_type", f"timestamp {t!r} is not in {unit}, like the stream's first pose")
        if self._last_key is not None and not key > self._last_key:
            raise InvalidPose(
                "non_increasing_time", f"timestamp {t} does not increase on the previous pose ({self._last_key})"
            )
        try:
            pv = np.asarray(p, dtype=np.float64).reshape(-1)
            qv = np.asarray(q, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidPose("type", "p and q must be numbers") from None
        if pv.shape != (3,):
            raise InvalidPose("shape", f"p must hold 3 numbers, got {pv.size}")
        if qv.shape != (4,):
            raise InvalidPose("shape", f"q must hold 4 numbers, got {qv.size}")
        if not np.isfinite(pv).all():
            raise InvalidPose("nonfinite_position", f"position {pv.tolist()} is not finite")
        if not np.isfinite(qv).all():
            raise InvalidPose("nonfinite_quaternion", f"quaternion {qv.tolist()} is not finite")
        if self.quat_order == "xyzw":
            qv = qv[[3, 0, 1, 2]]
        norm = math.sqrt(float(qv @ qv))
        if norm == 0:
            raise InvalidPose("zero_quaternion", "quaternion is zero")
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise InvalidPose("non_unit_quaternion", f"quaternion norm {norm:.6g} is not within {QUAT_NORM_TOLERANCE} of 1")
        if self._ns is None:
            self._ns = ns
            self._unit = 1e-9 if ns else 1.0
            self._back, self._fwd = window_reach(self.window, self.mode, ns)
            self._gap = span(self.max_gap, ns)
            self._reanchor_after = span(2 * self.window, ns)
        return key, pv, qv / norm

    def _accept(self, key, p, q, emitted: list) -> None:
        if self._last_q is not None and float(q @ self._last_q) < 0:
            q = -q
        if self._end > self._start and key - self._last_key > self._gap:
            self._close_segment(emitted)
        self._last_key, self._last_q = key, q
        if self.mode == "centered":
            while self._next < self._end and key - self._keys[self._next] > self._fwd:
                self._emit(self._next, self._end, emitted)
                self._next += 1
        self._ensure_capacity()
        j = self._end
        self._keys[j] = key
        self._x[j, :3] = p
        self._x[j, 3:] = q
        self._end = j + 1
        if self._anchor_key is None or key - self._anchor_key > self._reanchor_after:
            self._reanchor()
        else:
            prefix_sums(self._keys, self._unit, self._x, j, j + 1, self._anchor_key, self._anchor_x, 1 / self._h, self._pre[j:])
        if self.mode == "causal":
            self._emit(j, j + 1, emitted)
            self._next = j + 1
        self._start = min(self._lo, self._next)

    def _emit(self, i: int, hi: int, emitted: list) -> None:
        keys = self._keys
        while keys[i] - keys[self._lo] > self._back:
            self._lo += 1
        lo = self._lo
        if is_narrow(keys, self._unit, lo, hi, self._h):  # sum about the target itself
            sums = np.empty(N_FEATURES)
            direct_sums(keys, self._unit, self._x, lo, hi, i, 1 / self._h, sums)
            emitted.append((keys[i], self._x[i].copy(), sums, 0.0, hi - lo))
            return
        delta = float(keys[i] - self._anchor_key) * self._unit / self._h
        emitted.append((keys[i], self._x[i].copy(), self._pre[hi] - self._pre[lo], delta, hi - lo))

    def _close_segment(self, emitted: list) -> None:
        while self._next < self._end:
            self._emit(self._next, self._end, emitted)
            self._next += 1
        self._reset_buffer()

    def _finish(self, emitted: list) -> Estimates:
        m = len(emitted)
        keys = np.array([e[0] for e in emitted], dtype=np.int64 if self._ns else np.float64)
        x = np.array([e[1] for e in emitted]).reshape(m, 7)
        sums = np.array([e[2] for e in emitted]).reshape(m, N_FEATURES)
        delta = np.array([e[3] for e in emitted], dtype=np.float64)
        count = np.array([e[4] for e in emitted], dtype=np.int64)
        rows = np.empty((m, N_OUT))
        if m:
            solve_windows(sums, delta, np.ascontiguousarray(x[:, 3:]), self._h, self.min_samples, rows)
        return Estimates.from_rows(keys, x[:, :3], x[:, 3:], rows, count, self.window, self.mode)


def _plain(t):
    return t.item() if isinstance(t, np.generic) else t
