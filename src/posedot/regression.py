"""Windowed constant-acceleration regression (Sittel, Müller & Burgard 2013, Alg. 1-2): the sums.

Compiled (numba) kernels on numpy arrays, shared by the batch and the streaming estimators; no
I/O. A window is a vector of sums over its samples in a local frame (posedot.layout), so a window
is a difference of prefix sums and a sliding window an add/remove update. Keeping the anchor and
the scale local keeps every sum O(1) in magnitude, whatever the epoch of the timestamps. The
window's solution from its sums is posedot.solve.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .layout import N_CHANNELS, N_FEATURES, N_OUT, N_PAIRS, OUT_VALID, OUTPUTS, PAIR_I, PAIR_J, Y0, YY0  # noqa: F401
from .solve import DEGENERATE_DET, solve_row, solve_windows, solve_windows_parallel  # noqa: F401


@njit(cache=True, inline="always")
def add_features(u, y, w, out):
    """out += w * features of one sample (local time u, local values y: 7 of them, an array or a tuple)."""
    u2 = u * u
    out[0] += w
    out[1] += w * u
    out[2] += w * u2
    out[3] += w * u2 * u
    out[4] += w * u2 * u2
    for c in range(N_CHANNELS):
        yc = w * y[c]
        out[Y0 + 3 * c] += yc
        out[Y0 + 3 * c + 1] += yc * u
        out[Y0 + 3 * c + 2] += yc * u2
    k = YY0
    for i in range(3):
        for j in range(i, 3):
            out[k] += w * y[i] * y[j]
            k += 1
    for i in range(3, 7):
        for j in range(i, 7):
            out[k] += w * y[i] * y[j]
            k += 1


@njit(cache=True)
def prefix_sums(keys, unit, x, start, stop, t_anchor, x_anchor, inv_h, pre):
    """pre[k] = pre[0] + Σ features of samples start .. start+k-1, about (t_anchor, x_anchor).

    keys: timestamps (int64 ns or float s), unit: seconds per key unit. The
    difference keys[j] - t_anchor is taken in the keys' own type (exact).
    """
    y = np.empty(N_CHANNELS)
    for j in range(start, stop):
        k = j - start
        for c in range(N_CHANNELS):
            y[c] = x[j, c] - x_anchor[c]
        for f in range(N_FEATURES):
            pre[k + 1, f] = pre[k, f]
        add_features((keys[j] - t_anchor) * unit * inv_h, y, 1.0, pre[k + 1])


@njit(cache=True)
def direct_sums(keys, unit, x, lo, hi, i, inv_h, out, y):
    """Sums of window [lo, hi) about its own target i.

    For windows much narrower than nominal (segment ends, sparse data), where
    shifting sums from a distant anchor would cancel digits. y: N_CHANNELS of scratch.
    """
    for f in range(N_FEATURES):
        out[f] = 0.0
    for j in range(lo, hi):
        for c in range(N_CHANNELS):
            y[c] = x[j, c] - x[i, c]
        add_features((keys[j] - keys[i]) * unit * inv_h, y, 1.0, out)


#: A window's Σ y_c² over positions (c = x, y, z) below CANCELLED × the sum it was taken from
#: means samples outside it (a jump, or an absurd pose elsewhere in the block) cancelled its
#: digits: it is summed again, directly. A ratio of squares, so it does not depend on the unit;
#: at 1e-6 the window's linear sums keep ~13 of their 16 digits relative to its own spread.
CANCELLED = 1e-6
SQUARES = (YY0, YY0 + 3, YY0 + 5)  # Σ x², Σ y², Σ z² in the feature vector


@njit(cache=True, inline="always")
def cancelled(window, xx, yy, zz):
    """True when the window's position squares lost their digits to the totals xx, yy, zz (NaN included)."""
    return not (window[SQUARES[0]] >= CANCELLED * xx and window[SQUARES[1]] >= CANCELLED * yy
                and window[SQUARES[2]] >= CANCELLED * zz)


#: A window whose mean position lies more than OFF_ANCHOR times its own magnitude and spread away from
#: the anchor (an absurd pose as the anchor) has its sums about the anchor lose more digits than the
#: positions' own float resolution costs: it is summed about its own target instead.
OFF_ANCHOR = 100.0


@njit(cache=True, inline="always")
def off_anchor(window, anchor):
    """True when, on some position axis, the window's mean offset ȳ from the anchor exceeds OFF_ANCHOR × √(x̄² + s²)
    (x̄ = anchor + ȳ its mean position, s its spread); NaN included. Unit-free, and a static or quantised axis
    (s = 0) does not trip it unless it sits at the origin; overflowed squares (an anchor past 1e150 m) do. A window
    holds a sample (n ≥ 1)."""
    n = window[0]
    for c in range(3):
        m, sq = window[Y0 + 3 * c] / n, window[SQUARES[c]] / n
        mean = anchor[c] + m
        if not (sq < np.inf and m * m <= OFF_ANCHOR * OFF_ANCHOR * (mean * mean + max(sq - m * m, 0.0))):
            return True
    return False


#: Narrow windows of at most this many samples are summed directly (O(samples) each). A wider
#: one (a window far longer than the data: a huge query window) takes the prefix sums, whose
#: anchor is then within the window anyway, so the re-estimate of n poses stays O(n).
DIRECT_MAX = 64


@njit(cache=True, inline="always")
def is_narrow(keys, unit, lo, hi, h, narrow_n):
    """A window spanning less than half the nominal one: h = window / 2 seconds, or fewer
    than narrow_n samples for a sample window (narrow_n > 0); and of at most DIRECT_MAX samples."""
    if hi - lo > DIRECT_MAX:
        return False
    if narrow_n > 0:
        return hi - lo < narrow_n
    return (keys[hi - 1] - keys[lo]) * unit < h


@njit(cache=True, error_model="numpy")
def _estimate_block_range(keys, unit, x, lo, hi, b_start, b_end, b0, b1, h, narrow_n, min_samples, out):
    inv_h = 1.0 / h
    width = 0
    for b in range(b0, b1):
        width = max(width, hi[b_end[b] - 1] - lo[b_start[b]])
    pre = np.empty((width + 1, N_FEATURES))
    sums, y = np.empty(N_FEATURES), np.empty(N_CHANNELS)
    for b in range(b0, b1):
        i0, i1 = b_start[b], b_end[b]
        base = lo[i0]
        anchor = (i0 + i1 - 1) // 2
        x_anchor = x[anchor]
        pre[0] = 0.0
        prefix_sums(keys, unit, x, base, hi[i1 - 1], keys[anchor], x_anchor, inv_h, pre)
        for i in range(i0, i1):
            direct = is_narrow(keys, unit, lo[i], hi[i], h, narrow_n)
            if not direct:
                top, bottom = pre[hi[i] - base], pre[lo[i] - base]
                for f in range(N_FEATURES):
                    sums[f] = top[f] - bottom[f]
                direct = cancelled(sums, top[SQUARES[0]], top[SQUARES[1]], top[SQUARES[2]]) or off_anchor(sums, x_anchor)
            if direct:
                direct_sums(keys, unit, x, lo[i], hi[i], i, inv_h, sums, y)
                delta = 0.0
            else:
                delta = (keys[i] - keys[anchor]) * unit * inv_h
            solve_row(sums, delta, x[i, 3:], h, min_samples, out[i])


@njit(cache=True, parallel=True)
def estimate_blocks(keys, unit, x, lo, hi, b_start, b_end, h, narrow_n, min_samples, out, chunks):
    """Solve every target of every block; out: (n, N_OUT). Chunks of blocks run in parallel.

    A block's targets share an anchor (its middle sample); its windows are
    differences of prefix sums over the samples they touch, in that frame.
    """
    nb = len(b_start)
    chunks = max(1, min(nb, chunks))
    for c in prange(chunks):
        _estimate_block_range(keys, unit, x, lo, hi, b_start, b_end, c * nb // chunks, (c + 1) * nb // chunks, h, narrow_n, min_samples, out)
