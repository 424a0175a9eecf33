"""Degenerate windows, dropouts and bad input in batch."""

import numpy as np
import pytest

import posedot
from posedot import InvalidPose
from posedot.synthetic import jittered_times, truth


def _poses(n=200, rate=100.0, seed=0):
    t = jittered_times(n, rate, seed=seed)
    tr = truth(t)
    return t, tr["p"].copy(), tr["q"].copy()


@pytest.mark.parametrize("unit", [1e-6, 1.0, 1e6])
def test_degenerate_windows_are_invalid_whatever_the_time_scale(unit):
    # three samples, two of them 1e-9 of the window apart: the fit is
    # degenerate at any time unit, and A is tiny but non-zero
    base = np.array([0.0, 0.4, 0.4 + 1e-9, 5.0, 5.3, 5.6, 5.9])
    t = base * unit
    tr = truth(base)
    est = posedot.estimate(t, tr["p"], tr["q"], window=2.0 * unit, max_gap=10 * unit)
    assert not est.valid[:3].any()
    assert np.isnan(est.v[:3]).all() and np.isnan(est.sigma_v[:3]).all()
    assert est.valid[3:].all()  # 4 well-spread samples fit fine, at any unit


def test_min_samples():
    t, p, q = _poses()
    est = posedot.estimate(t, p, q, window=0.035, min_samples=4)
    assert (est.valid == (est.n >= 4)).all()
    # two samples can never be fitted
    est = posedot.estimate(t[:2], p[:2], q[:2], window=1.0)
    assert not est.valid.any()


def test_exactly_three_samples_give_estimates_without_sigma():
    t, p, q = _poses(n=3)
    est = posedot.estimate(t, p, q, window=1.0)
    assert est.valid.all() and np.isfinite(est.v).all()
    assert np.isnan(est.sigma_v).all()  # no residual degrees of freedom


def test_dropouts_split_and_are_invalid():
    t, p, q = _poses(n=300)
    valid = np.ones(len(t), dtype=bool)
    valid[100:103] = False
    p[100:103] = np.nan
    q[100:103] = np.nan
    est = posedot.estimate(t, p, q, window=0.2, valid=valid)
    assert not est.valid[100:103].any() and np.isnan(est.v[100:103]).all()
    before = posedot.estimate(t[:100], p[:100], q[:100], window=0.2)
    after = posedot.estimate(t[103:], p[103:], q[103:], window=0.2)
    np.testing.assert_array_equal(est.n[:100], before.n)
    np.testing.assert_allclose(est.omega[:100], before.omega, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.omega[103:], after.omega, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "mutate, reason, index",
    [
        (lambda t, p, q: p.__setitem__((7, 1), np.nan), "nonfinite_position", 7),
        (lambda t, p, q: q.__setitem__((9, 0), np.inf), "nonfinite_quaternion", 9),
        (lambda t, p, q: q.__setitem__(11, 0.0), "zero_quaternion", 11),
        (lambda t, p, q: q.__setitem__(12, q[12] * 1.5), "non_unit_quaternion", 12),
        (lambda t, p, q: t.__setitem__(20, t[19]), "non_increasing_time", 20),
        (lambda t, p, q: t.__setitem__(30, t[29] - 1), "non_increasing_time", 30),
        (lambda t, p, q: t.__setitem__(5, np.nan), "nonfinite_time", 5),
    ],
)
def test_bad_input_names_sample_and_reason(mutate, reason, index):
    t, p, q = _poses()
    mutate(t, p, q)
    with pytest.raises(InvalidPose) as exc:
        posedot.estimate(t, p, q)
    assert exc.value.reason == reason and exc.value.index == index
    assert f"sample {index}" in str(exc.value)


def test_wrong_shapes():
    t, p, q = _poses()
    with pytest.raises(InvalidPose, match=r"p must have shape \(200, 3\)"):
        posedot.estimate(t, p[:, :2], q)
    with pytest.raises(InvalidPose, match=r"q must have shape \(200, 4\)"):
        posedot.estimate(t, p, q[:-1])
    with pytest.raises(InvalidPose, match="one-dimensional"):
        posedot.estimate(t[:, None], p, q)
    with pytest.raises(ValueError, match="window"):
        posedot.estimate(t, p, q, window=-1)
    with pytest.raises(ValueError, match="mode"):
        posedot.estimate(t, p, q, mode="acausal")


def test_near_unit_quaternions_are_normalised():
    t, p, q = _poses()
    a = posedot.estimate(t, p, q)
    b = posedot.estimate(t, p, q * 1.009)
    np.testing.assert_allclose(b.omega, a.omega, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(b.q, axis=1), 1.0, atol=1e-12)


def test_input_arrays_are_not_modified():
    t, p, q = _poses()
    copies = t.copy(), p.copy(), q.copy()
    q[::2] *= -1
    flipped = q.copy()
    posedot.estimate(t, p, q)
    np.testing.assert_array_equal(t, copies[0])
    np.testing.assert_array_equal(p, copies[1])
    np.testing.assert_array_equal(q, flipped)


@pytest.mark.parametrize(
    "bad,reason",
    [
        (np.inf, "nonfinite_time"),
        (-np.inf, "nonfinite_time"),
        (np.nan, "nonfinite_time"),
        (2**62 + 1, "time_out_of_range"),
        (-(2**62) - 1, "time_out_of_range"),
        (-(2**63), "time_out_of_range"),
        (2**63 - 1, "time_out_of_range"),
    ],
)
def test_times_that_are_not_finite_or_near_int64s_ends_are_refused(bad, reason):
    """In batch (InvalidPose naming the sample) and in streaming (a rejection, the estimator unchanged)."""
    ns = isinstance(bad, int)
    good = np.arange(10, dtype=np.int64) * 10_000_000 if ns else np.arange(10) / 100.0
    # the bad time where the times still increase: first if it is below them, else last
    t = np.array([bad, *good] if ns and bad < 0 else [*good, bad], dtype=good.dtype)
    p, q = np.zeros((len(t), 3)), np.tile([1.0, 0, 0, 0], (len(t), 1))
    with pytest.raises(InvalidPose) as err:
        posedot.estimate(t, p, q)
    assert err.value.reason == reason
    s = posedot.StreamingEstimator(mode="causal")
    up = s.push_many(good, p[:10], q[:10])
    assert not up.rejected
    up = s.push(bad, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    assert [r.reason for r in up.rejected] == [reason] and len(up.estimates) == 0
    up = s.push(good[-1] + (1 if ns else 0.01), [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    assert not up.rejected and len(up.estimates) == 1


def test_times_at_the_limits_are_accepted():
    t = np.array([-(2**62), -(2**62) + 10_000_000, 2**62 - 10_000_000, 2**62], dtype=np.int64)
    est = posedot.estimate(t, np.zeros((4, 3)), np.tile([1.0, 0, 0, 0], (4, 1)), max_gap=1.0)
    assert est.t.tolist() == t.tolist()
