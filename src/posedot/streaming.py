"""Streaming estimation: one pose at a time, O(1) amortised per pose."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .batch import Estimates, check_settings, window_reach
from .errors import InvalidPose
from .quaternion import _continuous_inplace
from .regression import N_FEATURES, N_OUT, complete_windows, prefix_sums, solve_windows
from .timebase import span
from .validation import QUAT_NORM_TOLERANCE, check_quat_order, problem_message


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
    accepted: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # per pushed pose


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

    def _ensure_capacity(self, m: int) -> None:
        if self._end + m <= self._cap:
            return
        keep = self._start
        live = self._end - keep
        cap = max(64, 2 * (live + m) + 16)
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
        """Add poses in time order; same result as pushing them one by one, in one vectorised pass."""
        n = len(t)
        if len(p) != n or len(q) != n:
            raise ValueError(f"t, p and q must have the same length, got {len(t)}, {len(p)}, {len(q)}")
        base = self._count
        self._count += n
        rejected: list[Rejection] = []
        index, keys, P, Q = self._structure(t, p, q, base, rejected)
        emitted: list[tuple] = []
        taken = np.zeros(n, dtype=bool)
        if len(index):
            accepted, unit_q = self._check_values(index, keys, P, Q, base, t, rejected)
            taken[index[accepted]] = True
            if accepted.any():
                self._ingest(keys[accepted], P[accepted], unit_q[accepted], emitted)
        rejected.sort(key=lambda r: r.index)
        return StreamUpdate(self._finish(emitted), rejected, taken)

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

    # -- checks ---------------------------------------------------------------
    def _structure(self, t, p, q, base: int, rejected: list):
        """Well-formed samples as arrays: (their indices, keys, p (m,3), q (m,4))."""
        n = len(t)
        ns = self._stream_is_ns(t)
        if ns is not None:
            try:
                keys = np.asarray(t, dtype=np.int64 if ns else np.float64)
                P = np.asarray(p, dtype=np.float64)
                Q = np.asarray(q, dtype=np.float64)
                if keys.shape == (n,) and P.shape == (n, 3) and Q.shape == (n, 4):
                    return np.arange(n), keys, P, Q
            except (TypeError, ValueError, OverflowError):
                pass
        # sample by sample: name what is wrong with each malformed one
        good, ks, ps, qs = [], [], [], []
        want = self._ns
        for k in range(n):
            try:
                key, is_ns, pv, qv = _check_structure(t[k], p[k], q[k])
                if want is None:
                    want = is_ns
                if is_ns != want:
                    unit = "integer nanoseconds" if want else "float seconds"
                    raise InvalidPose("time_type", f"timestamp {t[k]!r} is not in {unit}, like the stream's first pose")
            except InvalidPose as exc:
                rejected.append(Rejection(base + k, _plain(t[k]), exc.reason, str(exc)))
                continue
            good.append(k)
            ks.append(key)
            ps.append(pv)
            qs.append(qv)
        dtype = np.int64 if want else np.float64
        return (
            np.array(good, dtype=np.int64),
            np.array(ks, dtype=dtype),
            np.array(ps, dtype=np.float64).reshape(-1, 3),
            np.array(qs, dtype=np.float64).reshape(-1, 4),
        )

    def _stream_is_ns(self, t):
        """True/False when every timestamp is an int / a float, matching the stream; None otherwise."""
        if isinstance(t, np.ndarray):
            kinds = {t.dtype.kind}
        else:
            kinds = {"i" if type(v) is int or isinstance(v, np.integer) else "f" if type(v) is float or isinstance(v, np.floating) else "?" for v in t}
        if len(kinds) != 1 or kinds - {"i", "f"}:
            return None
        ns = kinds == {"i"}
        if self._ns is not None and ns != self._ns:
            return None
        return ns

    def _check_values(self, index, keys, P, Q, base: int, t, rejected: list) -> np.ndarray:
        """Accepted mask over the well-formed samples; appends a Rejection for each of the others."""
        if self.quat_order == "xyzw":
            Q = Q[:, [3, 0, 1, 2]]
        norm = np.sqrt(np.einsum("ij,ij->i", Q, Q))
        finite_t = np.ones(len(keys), dtype=bool) if keys.dtype.kind == "i" else np.isfinite(keys)
        codes = [
            ("non_unit_quaternion", ~(np.abs(norm - 1.0) <= QUAT_NORM_TOLERANCE)),
            ("zero_quaternion", norm == 0),
            ("nonfinite_quaternion", ~np.isfinite(Q).all(axis=1)),
            ("nonfinite_position", ~np.isfinite(P).all(axis=1)),
        ]
        pose_ok = finite_t.copy()
        for _, bad in codes:
            pose_ok &= ~bad
        # a sample is accepted when it is sound and later than every sample accepted before it
        if keys.dtype.kind == "i":
            floor = np.iinfo(np.int64).min
        else:
            floor = -np.inf
        seed = floor if self._last_key is None else self._last_key
        running = np.maximum.accumulate(np.concatenate([[seed], np.where(pose_ok, keys, floor)]).astype(keys.dtype))
        previous = running[:-1]
        increasing = keys > previous
        accepted = pose_ok & increasing
        for k in np.flatnonzero(~accepted):
            i = int(index[k])
            if not finite_t[k]:
                reason, msg = "nonfinite_time", f"timestamp {t[i]} is not finite"
            elif not increasing[k]:
                reason = "non_increasing_time"
                msg = f"timestamp {t[i]} does not increase on the previous pose ({previous[k].item()})"
            else:
                reason = next(code for code, bad in reversed(codes) if bad[k])
                msg = problem_message(reason, P[k], Q[k], norm[k])
            rejected.append(Rejection(base + i, _plain(t[i]), reason, msg))
        return accepted, Q / np.where(norm > 0, norm, 1.0)[:, None]

    # -- window bookkeeping ------------------------------------------------------
    def _ingest(self, keys, P, Q, emitted: list) -> None:
        """Append accepted samples (unit quaternions) in order, emitting what they complete."""
        if self._ns is None:
            ns = keys.dtype.kind == "i"
            self._ns = ns
            self._unit = 1e-9 if ns else 1.0
            self._back, self._fwd = window_reach(self.window, self.mode, ns)
            self._gap = span(self.max_gap, ns)
            self._reanchor_after = span(2 * self.window, ns)
        m = len(keys)
        X = np.empty((m + 1, 7))
        X[1:, :3] = P
        X[1:, 3:] = Q
        if self._last_q is not None:  # same side of the sphere as the previous pose
            X[0, 3:] = self._last_q
            _continuous_inplace(X[:, 3:])
        else:
            _continuous_inplace(X[1:, 3:])
        X = X[1:]
        # a step longer than max_gap (from the buffer's last pose, or within) starts a new segment
        steps = np.diff(keys) > self._gap
        cuts = [0] + (np.flatnonzero(steps) + 1).tolist() + [m]
        for a, b in zip(cuts[:-1], cuts[1:]):
            if self._end > self._start and keys[a] - self._last_key > self._gap:
                self._close_segment(emitted)
            self._append_run(keys[a:b], X[a:b], emitted)
            self._last_key = keys[b - 1]
        self._last_q = X[-1, 3:].copy()

    def _append_run(self, keys, X, emitted: list) -> None:
        """Samples of one segment: append in pieces that share an anchor, emitting after each."""
        m = len(keys)
        self._ensure_capacity(m)
        i = 0
        while i < m:
            j0 = self._end
            if self._anchor_key is None or keys[i] - self._anchor_key > self._reanchor_after:
                self._keys[j0] = keys[i]
                self._x[j0] = X[i]
                self._end = j0 + 1
                self._reanchor()  # the newest pose becomes the anchor
                i += 1
            else:
                stop = i + int(np.searchsorted(keys[i:] - self._anchor_key > self._reanchor_after, True))
                self._keys[j0 : j0 + stop - i] = keys[i:stop]
                self._x[j0 : j0 + stop - i] = X[i:stop]
                self._end = j0 + stop - i
                prefix_sums(self._keys, self._unit, self._x, j0, self._end, self._anchor_key, self._anchor_x, 1 / self._h, self._pre[j0:])
                i = stop
            self._emit(emitted, flush=False)

    def _emit(self, emitted: list, flush: bool) -> None:
        """Emit every pending target whose window is complete (all pending ones when flushing)."""
        k = self._end - self._next
        if k <= 0:
            return
        sums = np.empty((k, N_FEATURES))
        delta = np.empty(k)
        count = np.empty(k, dtype=np.int64)
        done, self._next, self._lo = complete_windows(
            self._keys, self._unit, self._x, self._pre, self._next, self._end, self._lo,
            self._back, self._fwd, flush, self.mode == "centered", self._anchor_key, self._h, sums, delta, count,
        )
        if done:
            first = self._next - done
            emitted.append((self._keys[first : self._next].copy(), self._x[first : self._next].copy(), sums[:done], delta[:done], count[:done]))
        self._start = min(self._lo, self._next)

    def _close_segment(self, emitted: list) -> None:
        if self._end > self._next:
            self._emit(emitted, flush=True)
        self._reset_buffer()

    def _finish(self, emitted: list) -> Estimates:
        dtype = np.int64 if self._ns else np.float64
        if emitted:
            keys, x, sums, delta, count = (np.concatenate(parts) for parts in zip(*emitted))
        else:
            keys, x, sums, delta, count = np.empty(0, dtype), np.empty((0, 7)), np.empty((0, N_FEATURES)), np.empty(0), np.empty(0, np.int64)
        rows = np.empty((len(keys), N_OUT))
        if len(keys):
            solve_windows(sums, delta, np.ascontiguousarray(x[:, 3:]), self._h, self.min_samples, rows)
        return Estimates.from_rows(keys, x[:, :3], x[:, 3:], rows, count, self.window, self.mode)


def _check_structure(t, p, q):
    """(key, is_ns, p (3,), q (4,)) of one sample, or InvalidPose naming what is malformed."""
    if isinstance(t, (bool, np.bool_)):
        raise InvalidPose("time_type", "t must be float seconds or integer nanoseconds, got bool")
    if isinstance(t, (int, np.integer)):
        if not -(2**63) <= int(t) < 2**63:
            raise InvalidPose("time_type", f"integer timestamp {t} does not fit int64 nanoseconds")
        key, ns = int(t), True
    elif isinstance(t, (float, np.floating)):
        key, ns = float(t), False
    else:
        raise InvalidPose("time_type", f"t must be float seconds or integer nanoseconds, got {type(t).__name__}")
    try:
        pv = np.asarray(p, dtype=np.float64).reshape(-1)
        qv = np.asarray(q, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidPose("type", "p and q must be numbers") from None
    if pv.shape != (3,):
        raise InvalidPose("shape", f"p must hold 3 numbers, got {pv.size}")
    if qv.shape != (4,):
        raise InvalidPose("shape", f"q must hold 4 numbers, got {qv.size}")
    return key, ns, pv, qv


def _plain(t):
    return t.item() if isinstance(t, np.generic) else t
