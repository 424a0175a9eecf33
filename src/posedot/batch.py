"""Batch estimation over whole arrays (the paper's Algorithm 3, vectorised)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numba
import numpy as np

from .quaternion import _continuous_inplace
from .regression import N_OUT, OUT_VALID, OUTPUTS, estimate_blocks
from .timebase import elapsed, is_ns, sample_bounds, span, window_bounds
from .validation import check_arrays
from .windows import MODES, Window  # noqa: F401  (MODES: re-exported)


@dataclass
class Estimates:
    """Per-pose estimates; every array has one row per input pose.

    Body frame: v, omega, a (time derivative of the body-frame velocity, i.e.
    the paper's a after a <- a - omega x v), alpha. World frame: v_world,
    a_world (first and second derivative of position). sigma_* are the
    standard deviations of each component. Rows whose window is too small or
    degenerate, or that are dropouts, have valid False and NaN values.
    window is Δt in seconds, or NaN for a window of window_samples samples;
    with method "smoother", the lag in seconds (0 in causal mode).
    """

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    v_world: np.ndarray
    a_world: np.ndarray
    sigma_v: np.ndarray
    sigma_omega: np.ndarray
    sigma_a: np.ndarray
    sigma_alpha: np.ndarray
    n: np.ndarray
    valid: np.ndarray
    window: float
    mode: str
    window_samples: int = 0
    method: str = "window"

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, n: int, window: float, mode: str, t=None, window_samples: int = 0, method: str = "window") -> "Estimates":
        vec = lambda: np.full((n, 3), np.nan)  # noqa: E731
        kw = {f.name: vec() for f in fields(cls) if f.name not in _SETTINGS + ("t", "p", "q", "n", "valid")}
        return cls(
            t=np.zeros(n) if t is None else t,
            p=vec(),
            q=np.full((n, 4), np.nan),
            n=np.zeros(n, dtype=np.int64),
            valid=np.zeros(n, dtype=bool),
            window=window,
            mode=mode,
            window_samples=window_samples,
            method=method,
            **kw,
        )

    @classmethod
    def from_rows(cls, t, p, q, rows: np.ndarray, n, window: float, mode: str, window_samples: int = 0,
                  method: str = "window") -> "Estimates":
        """Estimates whose fields are views into solved rows (k, N_OUT) of the regression kernel."""
        fields_out = {name: rows[:, 3 * j : 3 * j + 3] for j, name in enumerate(OUTPUTS)}
        return cls(t=t, p=p, q=q, n=n, valid=rows[:, OUT_VALID] > 0, window=window, mode=mode,
                   window_samples=window_samples, method=method, **fields_out)

    def take(self, index) -> "Estimates":
        """The rows at index (an int array, slice or bool mask)."""
        kw = {}
        for f in fields(self):
            val = getattr(self, f.name)
            kw[f.name] = val[index] if isinstance(val, np.ndarray) else val
        return type(self)(**kw)

    @classmethod
    def concat(cls, parts: list["Estimates"], window: float, mode: str, window_samples: int = 0,
               method: str = "window") -> "Estimates":
        if not parts:
            return cls.empty(0, window, mode, window_samples=window_samples, method=method)
        kw = {}
        for f in fields(cls):
            if f.name in _SETTINGS:
                continue
            kw[f.name] = np.concatenate([getattr(p, f.name) for p in parts])
        return cls(window=window, mode=mode, window_samples=window_samples, method=method, **kw)


_SETTINGS = ("window", "mode", "window_samples", "method")


def estimate(
    t,
    p,
    q,
    window: float | None = None,
    mode: str = "centered",
    *,
    window_samples: int | None = None,
    quat_order: str = "wxyz",
    max_gap: float | None = None,
    min_samples: int | None = None,
    valid=None,
    method: str = "window",
    lag: float | None = None,
    smoothing: tuple[float, float] | str | None = None,
    max_lag: float | None = None,
) -> Estimates:
    """Estimate body-frame velocities and accelerations for every pose.

    t: (n,) float seconds or int64 nanoseconds, strictly increasing, any epoch.
    p: (n, 3) positions in metres, world frame (z up).
    q: (n, 4) unit quaternions rotating body -> world, [w, x, y, z] (or
       [x, y, z, w] with quat_order="xyzw"); signs may flip freely.
    window: Δt in seconds (default 0.1). mode "centered" fits [t_i - Δt/2, t_i + Δt/2]
       (the paper); "causal" fits [t_i - Δt, t_i], evaluated at t_i. A sample
       on an edge, up to the timestamps' resolution, is in (real arithmetic).
    window_samples: instead of window, N samples: the (N-1)/2 on each side of
       pose i ("centered", N odd), or pose i and the N-1 before it ("causal").
    max_gap: a step in t longer than this splits the sequence (default: the
       window; 0.1 s with window_samples).
    min_samples: fewer samples in a window give an invalid estimate (default 3).
    valid: optional (n,) bool; False marks a dropout (tracking lost), whose
       p and q are ignored and which splits the sequence.
    method: "window" (the paper's, above) or "smoother": a fixed-lag Kalman
       smoother (posedot.smoother) whose estimate of pose i uses the samples
       up to t_i + lag (default 0.06 s; causal mode: lag 0, the filter alone);
       smoothing: "adaptive" (the default, None too: time scales from 0.012,
       0.007 s up to 32x, following the motion; the lag grows with them, to
       max_lag, default 0.5 s) or fixed (T_position, T_orientation) s. It takes no window; max_gap defaults to max(lag, 0.1 s)
       and min_samples to 5 (a cubic per axis, and one more
       for the noise scale).

    Raises InvalidPose naming the first bad sample.
    """
    from .smoother import smooth
    from .smoother_settings import check_method

    check_method(method, window, window_samples, lag, smoothing, max_lag)
    if method == "smoother":
        return smooth(t, p, q, mode, lag=lag, smoothing=smoothing, quat_order=quat_order, max_gap=max_gap,
                      min_samples=min_samples, valid=valid, max_lag=max_lag)
    win = Window.of(window, mode, max_gap, 3 if min_samples is None else min_samples, window_samples)
    keys, p, q, present = check_arrays(t, p, q, quat_order, valid)
    n = len(keys)
    ns = is_ns(keys)
    everywhere = bool(present.all())
    idx = slice(None) if everywhere else np.flatnonzero(present)
    k = keys[idx]
    m = len(k)
    # a new segment starts after a long step or a dropout
    brk = np.zeros(m, dtype=bool)
    brk[:1] = True
    if m > 1:
        brk[1:] = np.diff(k) > span(win.max_gap, ns)
        if not everywhere:
            brk[1:] |= np.diff(idx) > 1
    x = np.empty((m, 7))
    x[:, :3] = p[idx]
    x[:, 3:] = q[idx]
    _continuous_inplace(x[:, 3:])
    rows, count = _estimate_segments(k, x, brk, win)
    if not everywhere:
        full = np.full((n, N_OUT), np.nan)
        full[:, OUT_VALID] = 0.0
        full[idx] = rows
        rows = full
        full_count = np.zeros(n, dtype=np.int64)
        full_count[idx] = count
        count = full_count
    p_out, q_out = p.copy(), q.copy()
    if not everywhere:
        p_out[~present] = np.nan
        q_out[~present] = np.nan
    return Estimates.from_rows(np.asarray(t).copy(), p_out, q_out, rows, count, win.seconds, mode, win.samples)


def _estimate_segments(keys, x, brk, win: Window):
    """Solved rows (n, N_OUT) and window counts for samples that all carry poses; brk marks segment starts."""
    n = len(keys)
    ns = is_ns(keys)
    seg = np.cumsum(brk) - 1
    starts_seg = np.flatnonzero(brk)
    ends_seg = np.r_[starts_seg[1:], n]
    seg_start, seg_end = starts_seg[seg], ends_seg[seg]
    back_n, fwd_n, narrow_n = win.counts()
    if win.by_count:
        lo, hi = sample_bounds(seg_start, seg_end, back_n, fwd_n)
        blk = (np.arange(n) - seg_start) // win.block()
    else:
        lo, hi = window_bounds(keys, seg_start, seg_end, *win.reach(ns))
        blk = np.floor(elapsed(keys, keys[seg_start]) / win.block()).astype(np.int64)
    # blocks of targets 2 windows long, each with its own local frame
    new_block = brk.copy()
    new_block[1:] |= blk[1:] != blk[:-1]
    b_start = np.flatnonzero(new_block)
    b_end = np.r_[b_start[1:], n]
    rows = np.empty((n, N_OUT))
    unit = 1e-9 if ns else 1.0
    estimate_blocks(keys, unit, x, lo, hi, b_start, b_end, win.scale, narrow_n, win.min_samples, rows, 4 * numba.get_num_threads())
    return rows, hi - lo
