"""Batch estimation over whole arrays (the paper's Algorithm 3, vectorised)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .quaternion import make_continuous
from .regression import N_FEATURES, body_frame, features, fit_windows
from .timebase import elapsed, is_ns, span, window_bounds
from .validation import check_arrays

MODES = ("centered", "causal")


@dataclass
class Estimates:
    """Per-pose estimates; every array has one row per input pose.

    Body frame: v, omega, a (time derivative of the body-frame velocity, i.e.
    the paper's a after a <- a - omega x v), alpha. World frame: v_world,
    a_world (first and second derivative of position). sigma_* are the
    standard deviations of each component. Rows whose window is too small or
    degenerate, or that are dropouts, have valid False and NaN values.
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

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, n: int, window: float, mode: str, t=None) -> "Estimates":
        vec = lambda: np.full((n, 3), np.nan)  # noqa: E731
        kw = {f.name: vec() for f in fields(cls) if f.name not in ("t", "p", "q", "n", "valid", "window", "mode")}
        return cls(
            t=np.zeros(n) if t is None else t,
            p=vec(),
            q=np.full((n, 4), np.nan),
            n=np.zeros(n, dtype=np.int64),
            valid=np.zeros(n, dtype=bool),
            window=window,
            mode=mode,
            **kw,
        )

    def take(self, index) -> "Estimates":
        """The rows at index (an int array, slice or bool mask)."""
        kw = {}
        for f in fields(self):
            val = getattr(self, f.name)
            kw[f.name] = val[index] if isinstance(val, np.ndarray) else val
        return type(self)(**kw)

    @classmethod
    def concat(cls, parts: list["Estimates"], window: float, mode: str) -> "Estimates":
        if not parts:
            return cls.empty(0, window, mode)
        kw = {}
        for f in fields(cls):
            if f.name in ("window", "mode"):
                continue
            kw[f.name] = np.concatenate([getattr(p, f.name) for p in parts])
        return cls(window=window, mode=mode, **kw)


def check_settings(window: float, mode: str, max_gap: float | None, min_samples: int) -> float:
    """Validate estimator settings; return the effective max_gap."""
    if not (isinstance(window, (int, float)) and np.isfinite(window) and window > 0):
        raise ValueError(f"window must be a positive number of seconds, not {window!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be 'centered' or 'causal', not {mode!r}")
    if max_gap is None:
        max_gap = float(window)
    if not (isinstance(max_gap, (int, float)) and max_gap > 0):
        raise ValueError(f"max_gap must be a positive number of seconds, not {max_gap!r}")
    if not (isinstance(min_samples, (int, np.integer)) and min_samples >= 3):
        raise ValueError(f"min_samples must be an integer >= 3 (three parameters per channel), not {min_samples!r}")
    return float(max_gap)


def window_reach(window: float, mode: str, ns: bool):
    """(back, fwd): how far before and after its target a window reaches, in key units."""
    if mode == "centered":
        half = span(window / 2, ns)
        return half, half
    return span(window, ns), span(0.0, ns)


def estimate(
    t,
    p,
    q,
    window: float = 0.1,
    mode: str = "centered",
    *,
    quat_order: str = "wxyz",
    max_gap: float | None = None,
    min_samples: int = 3,
    valid=None,
) -> Estimates:
    """Estimate body-frame velocities and accelerations for every pose.

    t: (n,) float seconds or int64 nanoseconds, strictly increasing, any epoch.
    p: (n, 3) positions in metres, world frame (z up).
    q: (n, 4) unit quaternions rotating body -> world, [w, x, y, z] (or
       [x, y, z, w] with quat_order="xyzw"); signs may flip freely.
    window: Δt in seconds. mode "centered" fits [t_i - Δt/2, t_i + Δt/2]
       (the paper); "causal" fits [t_i - Δt, t_i], evaluated at t_i.
    max_gap: a step in t longer than this splits the sequence (default: window).
    min_samples: fewer samples in a window give an invalid estimate.
    valid: optional (n,) bool; False marks a dropout (tracking lost), whose
       p and q are ignored and which splits the sequence.

    Raises InvalidPose naming the first bad sample.
    """
    max_gap = check_settings(window, mode, max_gap, min_samples)
    keys, p, q, present = check_arrays(t, p, q, quat_order, valid)
    n = len(keys)
    t_out = np.asarray(t).copy()
    out = Estimates.empty(n, float(window), mode, t=t_out)
    out.p[present] = p[present]
    out.q[present] = q[present]
    idx = np.flatnonzero(present)
    if len(idx) == 0:
        return out
    ns = is_ns(keys)
    k = keys[idx]
    # a new segment starts after a long step or a dropout
    brk = np.zeros(len(idx), dtype=bool)
    brk[0] = True
    if len(idx) > 1:
        brk[1:] = (np.diff(k) > span(max_gap, ns)) | (np.diff(idx) > 1)
    x = np.concatenate([p[idx], make_continuous(q[idx])], axis=1)
    res = _estimate_segments(k, x, brk, float(window), mode, min_samples)
    for name, val in res.items():
        getattr(out, name)[idx] = val
    return out


#: padded entries per group of blocks; keeps the prefix sums in cache
_GROUP_ENTRIES = 1 << 14


def direct_sums(keys, x, lo, hi, targets, h):
    """Feature sums of the windows [lo[k], hi[k]) of targets[k], taken about each target itself.

    Used for windows much narrower than the nominal one (at segment ends, or
    sparse data), where shifting sums from a distant anchor would cancel digits.
    """
    width = int((hi - lo).max()) if len(targets) else 0
    j = lo[:, None] + np.arange(width)[None, :]
    inside = j < hi[:, None]
    j = np.where(inside, j, targets[:, None])
    u = elapsed(keys[j], keys[targets][:, None]) / h
    y = x[j] - x[targets][:, None, :]
    f = features(u.reshape(-1), y.reshape(-1, x.shape[1])).reshape(len(targets), width, N_FEATURES)
    f *= inside[:, :, None]
    return f.sum(axis=1)


def narrow_windows(keys, lo, hi, h) -> np.ndarray:
    """Targets whose window spans less than half the nominal window."""
    return elapsed(keys[hi - 1], keys[lo]) < h


def _estimate_segments(keys, x, brk, window, mode, min_samples) -> dict:
    """Estimates for samples that all carry poses; brk marks segment starts."""
    n = len(keys)
    ns = is_ns(keys)
    seg = np.cumsum(brk) - 1
    starts_seg = np.flatnonzero(brk)
    ends_seg = np.r_[starts_seg[1:], n]
    seg_start, seg_end = starts_seg[seg], ends_seg[seg]
    back, fwd = window_reach(window, mode, ns)
    lo, hi = window_bounds(keys, seg_start, seg_end, back, fwd)

    # Blocks of targets 2Δt long, each with its own anchor (a middle sample):
    # its windows' sums are prefix sums over the samples they touch, in local
    # coordinates, so nothing grows with the length of the sequence.
    h = window / 2
    since = elapsed(keys, keys[seg_start])
    blk = np.floor(since / (2 * window)).astype(np.int64)
    new_block = brk.copy()
    new_block[1:] |= blk[1:] != blk[:-1]
    block_of = np.cumsum(new_block) - 1
    b_start = np.flatnonzero(new_block)
    b_end = np.r_[b_start[1:], n]
    r_lo = lo[b_start]
    r_len = hi[b_end - 1] - r_lo
    anchor = (b_start + b_end - 1) // 2
    delta = elapsed(keys, keys[anchor[block_of]]) / h

    out = {
        name: np.empty((n, 3))
        for name in ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")
    }
    out["n"] = np.empty(n, dtype=np.int64)
    out["valid"] = np.empty(n, dtype=bool)
    nb = len(b_start)
    per_group = max(1, _GROUP_ENTRIES // max(1, int(np.median(r_len))))
    for g0 in range(0, nb, per_group):
        g1 = min(nb, g0 + per_group)
        lens = r_len[g0:g1]
        width = int(lens.max())
        rows = g1 - g0
        j = r_lo[g0:g1, None] + np.arange(width)[None, :]
        np.minimum(j, n - 1, out=j)
        anc = anchor[g0:g1]
        u = elapsed(keys[j], keys[anc][:, None]) / h
        y = x[j] - x[anc][:, None, :]
        feat = features(u.reshape(-1), y.reshape(-1, x.shape[1])).reshape(rows, width, N_FEATURES)
        pre = np.zeros((rows, width + 1, N_FEATURES))
        np.cumsum(feat, axis=1, out=pre[:, 1:])
        i0, i1 = b_start[g0], b_end[g1 - 1]
        r = block_of[i0:i1] - g0
        base = r_lo[block_of[i0:i1]]
        sums = pre[r, hi[i0:i1] - base] - pre[r, lo[i0:i1] - base]
        d = delta[i0:i1].copy()
        narrow = np.flatnonzero(narrow_windows(keys, lo[i0:i1], hi[i0:i1], h))
        if len(narrow):
            sums[narrow] = direct_sums(keys, x, lo[narrow + i0], hi[narrow + i0], narrow + i0, h)
            d[narrow] = 0.0
        fit = fit_windows(sums, d, h, min_samples)
        state = body_frame(x[i0:i1, 3:], fit)
        for name, val in vars(state).items():
            out[name][i0:i1] = val
        out["n"][i0:i1] = hi[i0:i1] - lo[i0:i1]
        out["valid"][i0:i1] = fit.valid
    return out
