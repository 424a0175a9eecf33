"""method="smoother": a fixed-lag Kalman smoother, beside the paper's sliding window.

Position is a constant-jerk chain per world axis; orientation an error-state
constant-jerk chain on SO(3) (nominal q; body-frame ω, α and jerk). Each
chain's time scale T sets its bandwidth (smoother_model); pose k's estimate
uses every sample of its segment up to t_k + lag. The noise scale is
estimated from the innovations (an exponential mean over TAU seconds), so σ
needs no noise setting. A gap longer than max_gap, or a dropout, restarts it.
"""

from __future__ import annotations

import numpy as np

from .compiled import copy_into, hot
from .regression import N_OUT, OUT_VALID
from .samples import sample_problem
from .smoother_adapt import adapt, start_scouts
from .smoother_back import estimate_row
from .smoother_kernel import (
    C_WIDTH,
    HORIZON,
    I_ADAPT,
    I_C_LEN,
    I_END,
    I_LEVEL,
    I_NEXT,
    I_OPEN,
    I_SEG,
    LEVELS,
    N_RING,
    N_SLOT_F,
    N_SLOT_I,
    N_WORK,
    RAW,
    S_HREF,
    S_T,
    forward,
    start_segment,
)
from .smoother_model import N
from .smoother_settings import TAU, Smoothing
from .timebase import beyond, edge_resolution, span
from .validation import QUAT_NORM_TOLERANCE, check_quat_order, to_wxyz


@hot
def _emit_next(b, ring, rkeys, slot_f, slot_i, ctab, min_n, work, o_slot, o_key, o_n, o_rows, o):
    """Estimate the slot's next pending pose from every sample it has (up to its lag), into output row o."""
    cap = ring.shape[1]
    k, m = slot_i[b, I_NEXT], slot_i[b, I_END] - 1
    o_n[o] = estimate_row(b, k, m, ring, slot_f, slot_i, ctab, slot_f[b, S_T], slot_f[b, S_T + 1], min_n, work, o_rows[o])
    o_slot[o], o_key[o] = b, rkeys[b, k % cap]
    copy_into(o_rows[o, N_OUT:], ring[b, k % cap, RAW:RAW + 7])
    slot_i[b, I_NEXT] = k + 1
    return o + 1


@hot
def _close(b, ring, rkeys, slot_f, slot_i, ctab, min_n, work, o_slot, o_key, o_n, o_rows, o):
    """The segment ends: every pending estimate, from the samples it has."""
    while slot_i[b, I_NEXT] < slot_i[b, I_END]:
        o = _emit_next(b, ring, rkeys, slot_f, slot_i, ctab, min_n, work, o_slot, o_key, o_n, o_rows, o)
    slot_i[b, I_OPEN] = 0
    return o


@hot
def _push(slots, keys, p, q, valid, first, ring, rkeys, slot_f, slot_i, ctab, last_key, has_last,
          unit, lags, gap, rel, res, tp, to, tau, min_n, tol, flush_all, codes, o_slot, o_key, o_n, o_rows, o, work):
    """Samples first.. in order, estimates into the outputs from row o on; returns (the next output row, the first
    sample not done: a full ring to grow). has_last: the slot has a last time (which the next must pass). lags: the
    lag at each level of time scales, in the keys' type (Smoothing.lags)."""
    cap = ring.shape[1]
    args = (ring, rkeys, slot_f, slot_i, ctab, min_n, work, o_slot, o_key, o_n, o_rows)
    if flush_all:
        for b in range(slot_i.shape[0]):
            o = _close(b, *args, o)
        return o, len(slots)
    for s in range(first, len(slots)):
        b, key = slots[s], keys[s]
        if valid[s]:
            codes[s] = sample_problem(key, has_last[b], last_key[b], p[s], q[s], tol)
            if codes[s] != 0:
                continue
        if not valid[s] or (slot_i[b, I_OPEN] and beyond(key, last_key[b], gap, rel, res)):  # a dropout, a gap
            o = _close(b, *args, o)
            if not valid[s]:
                continue
        lag = lags[slot_i[b, I_LEVEL]]  # the slot's lag before this pose's switch, if any
        while slot_i[b, I_NEXT] < slot_i[b, I_END] and beyond(key, rkeys[b, slot_i[b, I_NEXT] % cap], lag, rel, res):
            o = _emit_next(b, *args, o)
        if slot_i[b, I_END] - slot_i[b, I_NEXT] == cap:
            return o, s
        last_key[b], has_last[b] = key, True
        j = slot_i[b, I_END]
        h = (key - rkeys[b, (j - 1) % cap]) * unit
        if not slot_i[b, I_OPEN]:
            start_segment(b, j, p[s], q[s], ring, slot_f, slot_i, cap, tp, to, work)
            if slot_i[b, I_ADAPT]:
                start_scouts(b, slot_f)
            slot_i[b, I_OPEN] = 1
        elif not forward(b, j, key, p[s], q[s], h, ring, slot_f, slot_i, tau, work):
            o = _close(b, *args, o)  # an outlier: the segment ends before it, it has no estimate, the next starts anew
            o_slot[o], o_key[o], o_n[o] = b, key, 0
            o_rows[o, :OUT_VALID] = np.nan
            o_rows[o, OUT_VALID] = 0.0
            copy_into(o_rows[o, N_OUT:N_OUT + 3], p[s])
            copy_into(o_rows[o, N_OUT + 3:N_OUT + 7], q[s])
            o += 1
            continue
        r = j % cap
        rkeys[b, r] = key
        copy_into(ring[b, r, RAW:RAW + 3], p[s])
        copy_into(ring[b, r, RAW + 3:RAW + 7], q[s])
        slot_i[b, I_END] = j + 1
        if slot_i[b, I_ADAPT] and j > slot_i[b, I_SEG]:
            adapt(b, j, q[s], h, slot_f[b, S_HREF] if slot_f[b, S_HREF] > 0 else h, ring, slot_f, slot_i, tp, to, work)
        lag = lags[slot_i[b, I_LEVEL]]
        while slot_i[b, I_NEXT] < slot_i[b, I_END] and not beyond(rkeys[b, slot_i[b, I_NEXT] % cap] + lag, key, 0, rel, res):
            o = _emit_next(b, *args, o)
    return o, len(slots)


class MultiSmoother:
    """The smoother for many bodies (integer slots), all with the same settings and time type.

    push() takes poses of any bodies in arrival order and returns, like
    MultiStreamingEstimator.push, (slot per estimate, Estimates, rejection code per pose).
    """

    def __init__(self, slots: int, lag=None, smoothing=None, *, mode: str = "centered", ns: bool = False,
                 quat_order: str = "wxyz", max_gap=None, min_samples: int | None = None, capacity: int = 64,
                 max_lag=None):
        cfg = Smoothing.of(lag, smoothing, max_gap, min_samples, mode, max_lag)
        check_quat_order(quat_order)
        self.settings, self.ns, self.quat_order = cfg, ns, quat_order
        self.lag, self.max_gap, self.min_samples = cfg.lag, cfg.max_gap, cfg.min_samples
        self.window, self.mode, self.window_samples = cfg.lag, mode, 0  # as Estimates say them
        self._kd = np.int64 if ns else np.float64
        self._rel, self._res = edge_resolution(ns)
        if cfg.adaptive:  # its scouts read the smoother's nominal of HORIZON samples ago, which the ring must still hold
            capacity = max(capacity, HORIZON + 2)
        self._ring = np.zeros((slots, capacity, N_RING))
        self._rkeys = np.zeros((slots, capacity), self._kd)
        self._slot_f = np.zeros((slots, N_SLOT_F))
        self._slot_i = np.zeros((slots, N_SLOT_I), np.int64)
        self._ctab = np.full((slots, capacity + 1, C_WIDTH), -1.0)  # c_i = G^i K, G^i and σ² per lag length
        self._last_key = np.zeros(slots, self._kd)
        self._has_last = np.zeros(slots, np.bool_)
        self._work = np.zeros((N_WORK, N, N))
        self._slot_i[:, I_ADAPT] = LEVELS if cfg.adaptive else 0
        self._lags = np.array([span(lag, ns) for lag in cfg.lags()], self._kd)

    @property
    def slots(self) -> int:
        return self._slot_i.shape[0]

    def pending(self, slot: int) -> int:
        return int(self._slot_i[slot, I_END] - self._slot_i[slot, I_NEXT])

    def reset_slot(self, slot: int) -> None:
        """Forget a slot's stream (its pending estimates too), for a new body."""
        self._slot_i[slot] = 0
        self._slot_i[slot, I_ADAPT] = LEVELS if self.settings.adaptive else 0
        self._slot_f[slot] = 0.0
        self._ctab[slot] = -1.0  # no σ tabled under an epoch the new body will count again
        self._has_last[slot] = False

    def add_slots(self, count: int) -> None:
        grow = lambda a: np.concatenate([a, np.zeros((count,) + a.shape[1:], a.dtype)])  # noqa: E731
        for name in ("_ring", "_rkeys", "_slot_f", "_slot_i", "_ctab", "_last_key", "_has_last"):
            setattr(self, name, grow(getattr(self, name)))
        if count:
            self._slot_i[-count:, I_ADAPT] = LEVELS if self.settings.adaptive else 0

    def push(self, slots, t, p, q, valid=None):
        """Poses (slot, t, p, q[, valid]) in arrival order -> (slot per estimate, Estimates, codes per pose)."""
        slots = np.ascontiguousarray(slots, np.int64)
        n = len(slots)
        t = np.ascontiguousarray(t, self._kd)
        p = np.ascontiguousarray(p, np.float64).reshape(n, 3)
        q = np.ascontiguousarray(q, np.float64).reshape(n, 4)
        if self.quat_order == "xyzw":
            q = np.ascontiguousarray(to_wxyz(q, "xyzw"))
        valid = np.ones(n, np.bool_) if valid is None else np.ascontiguousarray(valid, np.bool_)
        return self._run(slots, t, p, q, valid, False)

    def flush(self):
        """End of all streams: every pending estimate, as push() returns them."""
        z = np.zeros(0, np.int64)
        return self._run(z, np.zeros(0, self._kd), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, np.bool_), True)

    def _run(self, slots, t, p, q, valid, flush_all):
        n = len(slots)
        codes = np.zeros(n, np.int64)
        room = n + int((self._slot_i[:, I_END] - self._slot_i[:, I_NEXT]).sum()) + 1  # at most one estimate a pose
        out = (np.empty(room, np.int64), np.empty(room, self._kd), np.empty(room, np.int64), np.empty((room, N_OUT + 7)))
        m = self.fill(slots, t, p, q, valid, flush_all, codes, out, 0)
        body, key, count, rows = (a[:m] for a in out)
        from .batch import Estimates

        est = Estimates.from_rows(key, rows[:, N_OUT:N_OUT + 3], rows[:, N_OUT + 3:], rows[:, :N_OUT], count,
                                  self.window, self.mode, method="smoother")
        return body, est, codes

    def fill(self, slots, t, p, q, valid, flush_all, codes, out, o: int) -> int:
        """The kernel over checked arrays, estimates into out = (slot, key, n, rows (k, N_OUT + 7)) from row o on,
        growing the rings as needed; returns the next free row."""
        cfg, first = self.settings, 0
        while True:
            o, first = _push(slots, t, p, q, valid, first, self._ring, self._rkeys, self._slot_f, self._slot_i, self._ctab,
                             self._last_key, self._has_last, 1e-9 if self.ns else 1.0, self._lags,
                             span(cfg.max_gap, self.ns), self._rel, self._res, cfg.position, cfg.orientation, TAU,
                             cfg.min_samples, QUAT_NORM_TOLERANCE, flush_all, codes, *out, o, self._work)
            if first >= len(slots):
                return o
            self._grow()

    def _grow(self) -> None:
        """Twice the ring, each sample at its index modulo the new capacity."""
        cap = self._ring.shape[1]
        new = 2 * cap
        for name in ("_ring", "_rkeys"):
            old = getattr(self, name)
            grown = np.zeros((old.shape[0], new) + old.shape[2:], old.dtype)
            for b in range(old.shape[0]):
                end = int(self._slot_i[b, I_END])
                live = np.arange(max(end - cap, 0), end)
                grown[b, live % new] = old[b, live % cap]
            setattr(self, name, grown)
        self._ctab = np.full((self.slots, new + 1, C_WIDTH), -1.0)
        self._slot_i[:, I_C_LEN] = 0


def smooth(t, p, q, mode="centered", *, lag=None, smoothing=None, quat_order="wxyz", max_gap=None, min_samples=None,
           valid=None, max_lag=None):
    """posedot.estimate(..., method="smoother"): every pose of one body through the streaming kernel, then a flush."""
    from .batch import Estimates
    from .timebase import is_ns
    from .validation import check_arrays

    keys, p, q, present = check_arrays(t, p, q, quat_order, valid)
    engine = MultiSmoother(1, lag, smoothing, mode=mode, ns=is_ns(keys), max_gap=max_gap, min_samples=min_samples,
                           capacity=64, max_lag=max_lag)
    n = len(keys)
    everywhere = bool(present.all())
    p_in = p if everywhere else np.where(present[:, None], p, 0.0)
    q_in = q if everywhere else np.where(present[:, None], q, np.array([1.0, 0.0, 0.0, 0.0]))
    m = int(present.sum())
    out = (np.empty(m + 1, np.int64), np.empty(m + 1, keys.dtype), np.empty(m + 1, np.int64), np.empty((m + 1, N_OUT + 7)))
    codes = np.zeros(n, np.int64)
    done = engine.fill(np.zeros(n, np.int64), np.ascontiguousarray(keys), np.ascontiguousarray(p_in),
                       np.ascontiguousarray(q_in), present, False, codes, out, 0)
    done = engine.fill(np.zeros(0, np.int64), keys[:0], p_in[:0], q_in[:0], present[:0], True, codes[:0], out, done)
    if codes.any() or done != m:  # check_arrays refuses all the kernel does, and each pose has one estimate
        raise RuntimeError(f"the smoother gave {done} estimates of {m} poses, refusing {int(np.count_nonzero(codes))}")
    rows, count = out[3][:m, :N_OUT], out[2][:m]
    if not everywhere:  # dropouts: NaN rows of n 0
        full_rows, full_n = np.full((n, N_OUT), np.nan), np.zeros(n, np.int64)
        full_rows[:, OUT_VALID] = 0.0
        full_rows[present], full_n[present] = rows, count
        rows, count = full_rows, full_n
    p_out, q_out = p.copy(), q.copy()
    p_out[~present], q_out[~present] = np.nan, np.nan
    return Estimates.from_rows(np.asarray(t).copy(), p_out, q_out, rows, count, engine.window, mode, method="smoother")
