"""The streaming estimator: same results as batch, O(1) state, clean rejections."""

import numpy as np
import pytest

import posedot
from posedot.synthetic import jittered_times, truth

from helpers import FIELDS, noisy, rel_err, stream

TOL = 1e-9  # of each quantity's scale, as for paper-exactness


def _check_same(batch, streamed):
    assert np.array_equal(streamed.t, batch.t)
    assert np.array_equal(streamed.valid, batch.valid)
    assert np.array_equal(streamed.n, batch.n)
    for k in FIELDS:
        assert rel_err(getattr(batch, k), getattr(streamed, k)) <= TOL, k


@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("epoch", ["zero", "unix", "ns"])
def test_stream_equals_batch(mode, epoch):
    t = jittered_times(3000, 400.0, seed=11)
    tr = truth(t)
    p, q = noisy(tr, 5e-4, 0.1, seed=2, flip=0.3)
    if epoch == "unix":
        t = t + 1_700_000_000.0
    elif epoch == "ns":
        t = np.round(t * 1e9).astype(np.int64) + 1_700_000_000 * 10**9
    batch = posedot.estimate(t, p, q, window=0.05, mode=mode)
    _check_same(batch, stream(t, p, q, window=0.05, mode=mode))


@pytest.mark.parametrize("mode", ["centered", "causal"])
def test_push_many_equals_push(mode):
    t = jittered_times(1500, 300.0, seed=12)
    tr = truth(t)
    p, q = noisy(tr, 5e-4, 0.1, seed=3)
    one = stream(t, p, q, window=0.04, mode=mode)
    many = stream(t, p, q, chunk=97, window=0.04, mode=mode)
    _check_same(one, many)


def test_gaps_split_stream_like_batch():
    t = jittered_times(2000, 200.0, seed=13)
    t[700:] += 0.5  # gap longer than max_gap
    t[1500:] += 0.031  # gap just over a 0.03 s max_gap
    tr = truth(t)
    p, q = noisy(tr, 5e-4, 0.1, seed=4)
    for mode in ("centered", "causal"):
        batch = posedot.estimate(t, p, q, window=0.06, mode=mode, max_gap=0.03)
        _check_same(batch, stream(t, p, q, window=0.06, mode=mode, max_gap=0.03))
        # no window spans a gap: the pieces estimate as separate sequences
        for a, b in ((0, 700), (700, 1500), (1500, 2000)):
            part = posedot.estimate(t[a:b], p[a:b], q[a:b], window=0.06, mode=mode, max_gap=0.03)
            for k in FIELDS:
                assert rel_err(getattr(part, k), getattr(batch, k)[a:b]) <= TOL


def test_long_stream_at_1khz_on_unix_epoch():
    # a shorter run of scripts/stream_hour.py: 5 minutes at 1 kHz, pushed in chunks
    n = 300_000
    t = 1_700_000_000.0 + jittered_times(n, 1000.0, seed=14)
    tr = truth(t - t[0], speed=0.3)
    p, q = noisy(tr, 3e-4, 0.05, seed=5)
    batch = posedot.estimate(t, p, q, window=0.05)
    _check_same(batch, stream(t, p, q, chunk=1000, window=0.05))


def test_centered_emits_only_when_the_window_has_filled():
    s = posedot.StreamingEstimator(window=0.1)
    t = np.arange(0, 0.5, 0.01)
    tr = truth(t)
    emitted_at = {}
    for i, ti in enumerate(t):
        for te in s.push(float(ti), tr["p"][i], tr["q"][i]).estimates.t:
            emitted_at[round(float(te), 6)] = float(ti)
    for te, tp in emitted_at.items():
        assert tp - te > 0.05 - 1e-12 and tp - te < 0.05 + 0.01 + 1e-9  # the first pose past t + Δt/2
    rest = s.flush()
    assert len(emitted_at) + len(rest) == len(t) and s.pending == 0


def test_causal_emits_every_pose_at_once():
    s = posedot.StreamingEstimator(window=0.1, mode="causal")
    tr = truth(np.arange(0, 0.2, 0.01))
    for i, ti in enumerate(np.arange(0, 0.2, 0.01)):
        out = s.push(float(ti), tr["p"][i], tr["q"][i]).estimates
        assert len(out) == 1 and out.t[0] == ti
    assert len(s.flush()) == 0


def test_state_stays_bounded():
    s = posedot.StreamingEstimator(window=0.02)
    t = jittered_times(20000, 1000.0, seed=15)
    tr = truth(t)
    for i in range(0, len(t), 500):
        s.push_many(t[i : i + 500].tolist(), tr["p"][i : i + 500], tr["q"][i : i + 500])
        st = s._engine._st[0]
        assert st[1] - st[0] <= 2 * 25  # buffered: the window back and the pending poses only
        assert s._engine._keys.shape[1] <= 4 * (25 + 500) + 64


BAD = [
    (float("nan"), [0, 0, 0], [1, 0, 0, 0], "nonfinite_time"),
    (None, [0, 0, 0], [1, 0, 0, 0], "time_type"),
    ("STAMP", [0, 0, 0], [1, 0, 0, 0], "time_type"),
    ("DUP", [0, 0, 0], [1, 0, 0, 0], "non_increasing_time"),
    ("BACK", [0, 0, 0], [1, 0, 0, 0], "non_increasing_time"),
    ("NEXT", [0, float("inf"), 0], [1, 0, 0, 0], "nonfinite_position"),
    ("NEXT", [0, 0, 0], [float("nan"), 0, 0, 0], "nonfinite_quaternion"),
    ("NEXT", [0, 0, 0], [0, 0, 0, 0], "zero_quaternion"),
    ("NEXT", [0, 0, 0], [0.5, 0, 0, 0], "non_unit_quaternion"),
    ("NEXT", [0, 0], [1, 0, 0, 0], "shape"),
    ("NEXT", [0, 0, 0], [1, 0, 0], "shape"),
    ("NEXT", "abc", [1, 0, 0, 0], "type"),
]


@pytest.mark.parametrize("mode", ["centered", "causal"])
def test_rejected_samples_change_nothing(mode):
    t = jittered_times(400, 200.0, seed=16)
    tr = truth(t)
    p, q = noisy(tr, 5e-4, 0.1, seed=6, flip=0.3)
    clean = stream(t, p, q, window=0.05, mode=mode)
    s = posedot.StreamingEstimator(window=0.05, mode=mode)
    parts, reasons = [], []
    rng = np.random.default_rng(0)
    for i in range(len(t)):
        if i > 0 and rng.random() < 0.3:
            bt, bp, bq, reason = BAD[rng.integers(len(BAD))]
            bt = {"DUP": t[i - 1], "BACK": t[i - 1] - 0.5, "NEXT": t[i], "STAMP": "12:00"}.get(bt, bt) if isinstance(bt, str) or bt is None else bt
            up = s.push(bt, bp, bq)
            assert len(up.rejected) == 1 and len(up.estimates) == 0 and not up.accepted.any()
            assert up.rejected[0].reason == reason, (up.rejected[0], reason)
            assert str(up.rejected[0]).startswith("sample ")
            reasons.append(reason)
        up = s.push(float(t[i]), p[i], q[i])
        assert not up.rejected
        parts.append(up.estimates)
    parts.append(s.flush())
    _check_same(clean, posedot.Estimates.concat(parts, 0.05, mode))
    assert len(set(reasons)) > 5


def test_time_type_is_fixed_by_the_first_pose():
    s = posedot.StreamingEstimator()
    assert not s.push(1_000_000_000, [0, 0, 0], [1, 0, 0, 0]).rejected
    rej = s.push(1.5, [0, 0, 0], [1, 0, 0, 0]).rejected
    assert rej and rej[0].reason == "time_type" and "nanoseconds" in rej[0].message


def test_xyzw_order_and_normalisation():
    t = jittered_times(300, 200.0, seed=17)
    tr = truth(t)
    q_xyzw = tr["q"][:, [1, 2, 3, 0]] * 1.004  # slightly off unit norm: normalised
    a = stream(t, tr["p"], tr["q"], window=0.05)
    b = stream(t, tr["p"], q_xyzw, window=0.05, quat_order="xyzw")
    _check_same(a, b)
    assert np.allclose(np.linalg.norm(b.q, axis=1), 1.0, atol=1e-12)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="window"):
        posedot.StreamingEstimator(window=0)
    with pytest.raises(ValueError, match="mode"):
        posedot.StreamingEstimator(mode="forward")
    with pytest.raises(ValueError, match="quat_order"):
        posedot.StreamingEstimator(quat_order="zyxw")
    with pytest.raises(ValueError, match="min_samples"):
        posedot.StreamingEstimator(min_samples=2)
