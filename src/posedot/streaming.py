"""Streaming estimation: one pose at a time, O(1) amortised per pose."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .batch import Estimates
from .errors import InvalidPose
from .onepose import OneBodySmoother, OneBodyWindow, pose_numbers
from .rowview import ROW, RowEstimates
from .samples import rejection
from .smoother_settings import Smoothing, check_method
from .validation import check_quat_order, to_wxyz
from .windows import Window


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
    """What one push produced: the estimates that became complete, and any rejections.

    From push() of a well-formed pose (after the stream's first), estimates
    is a RowEstimates (an Estimates whose fields are views of one array of
    rows, made when first read) and accepted is shared and read-only.
    """

    estimates: Estimates
    rejected: list[Rejection] = field(default_factory=list)
    accepted: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # per pushed pose


class StreamingEstimator:
    """Sliding-window estimator fed pose by pose.

    Same settings and same results as :func:`posedot.estimate` on the same
    poses. In "centered" mode pose i's estimate is emitted once a pose more
    than window/2 later arrives (with window_samples=N: once the (N-1)/2-th
    pose after it arrives), or at a gap, or at flush; in "causal" mode each
    push emits its own pose's estimate at once.

    The window sums are prefix sums in a local time frame (anchor and scale);
    the anchor moves to the newest pose every 2 windows and the sums of the
    buffered window are then recomputed exactly, so rounding never
    accumulates: O(window) once per window, O(1) amortised per pose. The
    state is a one-body `MultiStreamingEstimator`.

    method="smoother" (with lag, max_lag and smoothing, as in estimate) runs
    the fixed-lag smoother instead: pose i's estimate is emitted once a pose
    more than its lag later arrives (at once in causal mode), or at a gap, or
    at flush.
    """

    def __init__(
        self,
        window: float | None = None,
        mode: str = "centered",
        *,
        window_samples: int | None = None,
        quat_order: str = "wxyz",
        max_gap: float | None = None,
        min_samples: int | None = None,
        method: str = "window",
        lag: float | None = None,
        smoothing: tuple[float, float] | str | None = None,
        max_lag: float | None = None,
    ):
        check_quat_order(quat_order)
        check_method(method, window, window_samples, lag, smoothing, max_lag)
        self.method = method
        if method == "smoother":
            cfg = Smoothing.of(lag, smoothing, max_gap, min_samples, mode, max_lag)
            self.window, self.window_samples, self.max_gap, min_samples = cfg.lag, 0, cfg.max_gap, cfg.min_samples
        else:
            win = Window.of(window, mode, max_gap, 3 if min_samples is None else min_samples, window_samples)
            self.window, self.window_samples, self.max_gap = win.seconds, win.samples, win.max_gap
            min_samples = win.min_samples
        self.lag, self.smoothing, self.max_lag = lag, smoothing, max_lag
        self.mode = mode
        self.quat_order = quat_order
        self._xyzw = quat_order == "xyzw"
        self.min_samples = min_samples
        self._ns: bool | None = None  # fixed by the first well-formed pose
        self._engine: OneBodyWindow | OneBodySmoother | None = None
        self._count = 0  # samples pushed, accepted or not
        self._settings = {"window": self.window, "mode": mode, "window_samples": self.window_samples, "method": method}

    # -- public API -------------------------------------------------------------
    def push(self, t, p, q) -> StreamUpdate:
        """Add one pose; return the estimates that became complete (as push_many, to the bit).

        A well-formed pose after the first takes one compiled call (onepose);
        see StreamUpdate for what it returns.
        """
        engine = self._engine
        pose = None if engine is None else pose_numbers(t, p, q, self._ns, self._xyzw)
        if pose is None:  # the first pose (it fixes the time type), and any the checks below must name
            return self.push_many([t], [p], [q])
        index = self._count
        self._count += 1
        rows = engine.push_one(*pose)
        if rows is not None:
            return StreamUpdate(RowEstimates.of(rows, self._ns, self._settings), [], _ACCEPTED)
        nothing = RowEstimates.of(_NO_ROWS, self._ns, self._settings)
        code = engine.code()
        if not code:
            return StreamUpdate(nothing, [], _ACCEPTED)
        reason, msg = rejection(code, t, np.array(pose[1:4]), np.array(pose[4:]))
        return StreamUpdate(nothing, [Rejection(index, _plain(t), reason, msg)], _REFUSED)

    def push_many(self, t, p, q) -> StreamUpdate:
        """Add poses in time order; same result as pushing them one by one, in one compiled pass."""
        n = len(t)
        if len(p) != n or len(q) != n:
            raise ValueError(f"t, p and q must have the same length, got {len(t)}, {len(p)}, {len(q)}")
        base = self._count
        self._count += n
        rejected: list[Rejection] = []
        index, keys, P, Q = self._structure(t, p, q, base, rejected)
        taken = np.zeros(n, dtype=bool)
        if len(index) == 0:
            rejected.sort(key=lambda r: r.index)
            return StreamUpdate(self._empty(), rejected, taken)
        engine = self._engine_for(keys.dtype.kind == "i")
        _, est, codes = engine.push(np.zeros(len(keys), np.int64), keys, P, Q)
        taken[index[codes == 0]] = True
        for k in np.flatnonzero(codes):
            i = int(index[k])
            qk = to_wxyz(Q[k], self.quat_order)
            reason, msg = rejection(codes[k], t[i], P[k], qk)
            rejected.append(Rejection(base + i, _plain(t[i]), reason, msg))
        rejected.sort(key=lambda r: r.index)
        return StreamUpdate(est, rejected, taken)

    def gap(self) -> Estimates:
        """Tracking was lost: no window will span this point. Returns the estimates it completes."""
        if self._engine is None:
            return self._empty()
        kd = np.int64 if self._ns else np.float64
        _, est, _ = self._engine.push(np.zeros(1, np.int64), np.zeros(1, kd), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool))
        return est

    def flush(self) -> Estimates:
        """End of stream: emit every pending estimate (with the windows they have)."""
        if self._engine is None:
            return self._empty()
        return self._engine.flush()[1]

    @property
    def pending(self) -> int:
        """Poses received whose estimate is not yet emitted."""
        return 0 if self._engine is None else self._engine.pending(0)

    # -- internals ------------------------------------------------------------
    def _engine_for(self, ns: bool):
        if self._engine is None and self.method == "smoother":
            self._ns = ns
            self._engine = OneBodySmoother(lag=self.lag, smoothing=self.smoothing, max_lag=self.max_lag, mode=self.mode, ns=ns,
                                           quat_order=self.quat_order, max_gap=self.max_gap, min_samples=self.min_samples)
        if self._engine is None:
            self._ns = ns
            self._engine = OneBodyWindow(
                window=None if self.window_samples else self.window, mode=self.mode, ns=ns,
                window_samples=self.window_samples or None, quat_order=self.quat_order,
                max_gap=self.max_gap, min_samples=self.min_samples, capacity=64,
            )
        return self._engine

    def _empty(self) -> Estimates:
        t = np.zeros(0, dtype=np.int64 if self._ns else np.float64)
        return Estimates.empty(0, self.window, self.mode, t=t, window_samples=self.window_samples, method=self.method)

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


# what push() of one pose shares between its results: nothing that can change
_ACCEPTED, _REFUSED, _NO_ROWS = np.ones(1, bool), np.zeros(1, bool), np.zeros((0, ROW))
for _a in (_ACCEPTED, _REFUSED, _NO_ROWS):
    _a.setflags(write=False)


def _plain(t):
    return t.item() if isinstance(t, np.generic) else t
