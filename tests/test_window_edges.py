"""Window edges as real arithmetic decides them, and windows of a fixed number of samples.

On a uniform grid where Δt/2 is a whole number of periods, both edge samples
sit exactly at ±Δt/2: the paper's window holds them both. Motion x = sin πt,
whose acceleration -π² sin πt the constant-acceleration model fits with a
bias of about 0.02 m/s² at Δt = 0.1 s (the third derivative); a window one
sample short on one side costs up to 0.16 m/s².
"""

from pathlib import Path

import numpy as np
import pytest

import posedot
from posedot import paper
from posedot.recordings import read_pose_csv

from helpers import stream

RATES = (100, 120, 200, 240, 360)
MODEL_BIAS = 0.025  # m/s²: the model's own error on this motion at Δt = 0.1 s (0.018-0.020 measured)
WINDOW = 0.1


def grid(rate, t0, ns, seconds=6.0):
    """Uniform stamps (float s as t0 + k/rate, or int ns rounded to the ns) and the motion on them."""
    k = np.arange(int(seconds * rate))
    tau = k / rate
    t = np.int64(round(t0 * 1e9)) + np.round(k * 1e9 / rate).astype(np.int64) if ns else t0 + tau
    p = np.zeros((len(k), 3))
    p[:, 0] = np.sin(np.pi * tau)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(k), 1))
    return t, p, q, tau


def streamed(t, p, q, **kw):
    return stream(t, p, q, chunk=97, **kw)


CASES = [(r, t0, ns) for r in RATES for t0 in (0.0, 1.7e9) for ns in (False, True)]


@pytest.mark.parametrize("rate,t0,ns", CASES, ids=[f"{r}Hz-t0={t0:g}-{'ns' if ns else 's'}" for r, t0, ns in CASES])
def test_uniform_grid_windows_hold_both_edges(rate, t0, ns):
    t, p, q, tau = grid(rate, t0, ns)
    full = int(round(WINDOW * rate)) + 1
    inner = slice(rate, -rate)  # a whole second from either end
    truth = -np.pi**2 * np.sin(np.pi * tau)
    batch = posedot.estimate(t, p, q, window=WINDOW)
    assert (batch.n[inner] == full).all(), np.unique(batch.n[inner], return_counts=True)
    assert np.abs(batch.a_world[inner, 0] - truth[inner]).max() <= MODEL_BIAS
    stream = streamed(t, p, q, window=WINDOW)
    np.testing.assert_array_equal(stream.n, batch.n)
    assert np.abs(stream.a_world[inner, 0] - truth[inner]).max() <= MODEL_BIAS
    np.testing.assert_allclose(stream.a_world, batch.a_world, rtol=0, atol=1e-9)
    causal = posedot.estimate(t, p, q, window=WINDOW, mode="causal")
    assert (causal.n[inner] == full).all(), np.unique(causal.n[inner], return_counts=True)
    np.testing.assert_array_equal(streamed(t, p, q, window=WINDOW, mode="causal").n, causal.n)


def test_edge_sample_in_and_just_beyond_it_out():
    """Integer ns: a sample 1 ns past the stamps' resolution (1 ns) is out, on either side."""
    t = np.array([0, 50_000_000, 100_000_000, 150_000_002, 200_000_000], dtype=np.int64)
    p = np.zeros((5, 3))
    q = np.tile([1.0, 0, 0, 0], (5, 1))
    est = posedot.estimate(t, p, q, window=0.2, max_gap=1.0)
    # target 100 ms reaches [0, 200 ms]: all 5; target 150 ms + 2 ns reaches [50 ms + 2 ns, ...]: 50 ms is 2 ns out
    assert est.n[2] == 5
    assert est.n[3] == 3
    t2 = t.copy()
    t2[3] = 150_000_001  # 1 ns: within the resolution, so 50 ms is in
    assert posedot.estimate(t2, p, q, window=0.2, max_gap=1.0).n[3] == 4


def test_paper_takes_the_same_edge_rule():
    """The literal transcription on a uniform Unix-epoch grid: the same windows, the same numbers."""
    t, p, _, tau = grid(100, 1.7e9, ns=False, seconds=0.6)
    angle = 0.4 * tau
    q = np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=1)
    T = [(tuple(p[i]), tuple(q[i]), float(t[i])) for i in range(len(t))]
    ref = paper.pose_time_sequence_regression(T, WINDOW)
    est = posedot.estimate(t, p, q, window=WINDOW)
    inner = range(5, len(t) - 5)
    assert (est.n[list(inner)] == 11).all()
    for i in inner:
        v, om, a, al = ref[i]
        np.testing.assert_allclose(est.v[i], v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.omega[i], om, rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.a[i], a, rtol=0, atol=1e-7)
        np.testing.assert_allclose(est.alpha[i], al, rtol=0, atol=1e-7)


def test_jittered_real_data_keeps_its_windows():
    """BROAD (285.7 Hz, jittered): the edge rule changes no window against the strict comparison."""
    tab = read_pose_csv(Path(__file__).parent / "data" / "broad_07_excerpt.csv")
    t, p, q = tab.t[:600], np.nan_to_num(tab.p[:600]), np.where(tab.present[:600, None], tab.q[:600], [1.0, 0, 0, 0])
    assert tab.present[:600].all()
    est = posedot.estimate(t, p, q, window=0.05)
    d = t[None, :600] - t[:600, None]
    strict = (np.abs(d) <= 0.025).sum(axis=1)
    np.testing.assert_array_equal(est.n[50:550], strict[50:550])


@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("ns", [False, True])
def test_sample_window_equals_time_window_on_uniform_grid(mode, ns):
    t, p, q, _ = grid(200, 1.7e9, ns, seconds=3.0)
    p = p + 1e-4 * np.random.default_rng(1).standard_normal(p.shape)  # residuals well above rounding, for σ
    by_time = posedot.estimate(t, p, q, window=WINDOW, mode=mode)
    by_count = posedot.estimate(t, p, q, window_samples=21, mode=mode)
    assert by_count.window_samples == 21 and np.isnan(by_count.window)
    np.testing.assert_array_equal(by_count.n, by_time.n)
    for name in ("v", "omega", "a", "alpha", "v_world", "a_world"):
        np.testing.assert_allclose(getattr(by_count, name), getattr(by_time, name), rtol=1e-9, atol=1e-9, err_msg=name)
    # σ: the two use different local time scales, and the residual sum cancels digits (2e-7 measured, causal)
    for name in ("sigma_v", "sigma_omega", "sigma_a", "sigma_alpha"):
        ref = getattr(by_time, name)
        np.testing.assert_allclose(getattr(by_count, name), ref, rtol=0, atol=1e-6 * np.nanmax(ref), err_msg=name)
    stream = streamed(t, p, q, window_samples=21, mode=mode)
    np.testing.assert_array_equal(stream.n, by_count.n)
    np.testing.assert_allclose(stream.a_world, by_count.a_world, rtol=0, atol=1e-9)


def test_sample_window_is_symmetric_on_jittered_data_and_splits_at_gaps():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.004, 0.012, 400))
    t[200:] += 0.5  # a gap
    p = np.column_stack([np.sin(t), np.cos(t), t])
    q = np.tile([1.0, 0, 0, 0], (400, 1))
    est = posedot.estimate(t, p, q, window_samples=9)
    assert (est.n[4:196] == 9).all() and (est.n[204:396] == 9).all()
    assert est.n[199] == 5 and est.n[200] == 5  # the gap splits: 4 + the target on the near side only
    stream = streamed(t, p, q, window_samples=9)
    np.testing.assert_array_equal(stream.n, est.n)
    np.testing.assert_allclose(stream.v, est.v, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"window_samples": 10}, "odd"),
        ({"window_samples": 2}, ">= 3"),
        ({"window_samples": 11, "window": 0.1}, "not both"),
        ({"window_samples": 5, "min_samples": 7}, "exceeds"),
    ],
)
def test_sample_window_settings_are_checked(kw, message):
    t, p, q, _ = grid(100, 0.0, False, seconds=1.0)
    with pytest.raises(ValueError, match=message):
        posedot.estimate(t, p, q, **kw)
    with pytest.raises(ValueError, match=message):
        posedot.StreamingEstimator(**kw)


def test_a_sample_window_may_require_all_its_samples():
    t, p, q, _ = grid(100, 0.0, False, seconds=1.0)
    est = posedot.estimate(t, p, q, window_samples=5, min_samples=5)
    assert est.valid[2:-2].all() and not est.valid[:2].any() and not est.valid[-2:].any()
