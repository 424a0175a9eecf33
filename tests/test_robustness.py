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


def _with_absurd_position(huge):
    t, p, q = _poses(n=300)
    clean = posedot.estimate(t, p, q, window=0.05)
    p[150] = [huge, -huge, huge]
    return t, p, q, clean


@pytest.mark.parametrize("huge", [1e154, 1e200, 1e308])
def test_a_finite_but_absurd_position_never_gives_a_valid_row_that_is_not_finite(huge):
    """A pose of 1e308 m overflows its windows' sums: those rows are invalid, in batch and streaming alike."""
    t, p, q, _ = _with_absurd_position(huge)
    est = posedot.estimate(t, p, q, window=0.05)
    stream = posedot.StreamingEstimator(window=0.05)
    parts = [stream.push(t[i], p[i], q[i]).estimates for i in range(len(t))] + [stream.flush()]
    streamed = (np.concatenate([e.valid for e in parts]), np.concatenate([e.v for e in parts]))
    for valid, v in ((est.valid, est.v), streamed):
        assert np.isfinite(v[valid]).all()



def _streamed(t, p, q, **kw):
    stream = posedot.StreamingEstimator(**kw)
    parts = [stream.push(t[i], p[i], q[i]).estimates for i in range(len(t))] + [stream.flush()]
    return np.concatenate([e.v for e in parts]), np.concatenate([e.valid for e in parts])


#: settings, and the targets whose windows cannot reach sample 150 (100 Hz, jitter well under 5 ms)
_OUT_OF_REACH = [
    ({"window": 0.05}, lambda i, t: np.abs(t - t[150]) > 0.03),
    ({"window": 0.05, "mode": "causal"}, lambda i, t: (t < t[150]) | (t - t[150] > 0.055)),
    ({"window_samples": 9}, lambda i, t: np.abs(i - 150) > 4),
]


@pytest.mark.parametrize("huge", [1e3, 1e9, 1e100, 1e154])
@pytest.mark.parametrize("settings, out_of_reach", _OUT_OF_REACH)
def test_an_absurd_position_leaves_the_windows_that_do_not_reach_it_alone(huge, settings, out_of_reach):
    """Its squares would cancel the digits of every window differenced past it (prefix sums in batch, add and
    remove in streaming); those windows are summed again, so they match the clean data's to rounding."""
    t, p, q, _ = _with_absurd_position(huge)
    _, p_clean, _ = _poses(n=300)
    clean = posedot.estimate(t, p_clean, q, **settings)
    est = posedot.estimate(t, p, q, **settings)
    far = out_of_reach(np.arange(len(t)), t)
    assert clean.valid[far].sum() > 250  # (a causal window's first rows have too few samples)
    for v, valid in ((est.v, est.valid), _streamed(t, p, q, **settings)):
        np.testing.assert_array_equal(valid[far], clean.valid[far])
        np.testing.assert_allclose(v[far], clean.v[far], rtol=0, atol=1e-12)


@pytest.mark.parametrize("huge", [1e3, 1e9, 1e154])
def test_an_absurd_pose_as_the_anchor_of_the_sums_leaves_the_windows_that_do_not_reach_it_alone(huge):
    """Batch blocks and the streaming windows take their sums about an anchor pose; one absurd pose as that anchor
    would cost every window about it its digits (1 mm/s off at 1e9 m, valid). Each pose in turn is the absurd one."""
    t, p_clean, q = _poses(n=300)
    clean = posedot.estimate(t, p_clean, q, window=0.1)
    wrong = []
    for k in range(len(t)):
        p = p_clean.copy()
        p[k] = [huge, -huge, huge]
        far = np.abs(t - t[k]) > 0.07
        est = posedot.estimate(t, p, q, window=0.1)
        for how, (v, valid) in (("batch", (est.v, est.valid)), ("streaming", _streamed(t, p, q, window=0.1))):
            if not ((valid[far] == clean.valid[far]).all() and np.abs(v[far] - clean.v[far]).max() <= 1e-12):
                wrong.append((how, k))
    assert not wrong, wrong


@pytest.mark.parametrize("unit", [1e-6, 1.0, 1e6])
def test_off_anchor_trips_on_an_absurd_anchor_only_whatever_the_unit(unit):
    """White-box: a quantised, static axis one quantum off the anchor, or a body crossing the origin, is not off
    its anchor (its sums stay cheap: no O(window) resummation); an anchor 1e6 and 1e9 positions away is."""
    from posedot.regression import N_FEATURES, off_anchor, prefix_sums

    t = np.arange(50) / 100.0
    x = np.zeros((50, 7))
    x[:, 3] = 1.0
    x[:, 0] = 2.0 + np.round(np.sin(7 * t) * 1e3) / 1e7  # quantised to 0.1 mm about 2 m
    x[:, 1] = -0.5 + 3.0 * (t - 0.25)  # 3 m/s, through y = 0
    x[:, 2] = 0.7  # static
    x[:, :3] *= unit

    def sums_about(anchor_x):
        pre = np.zeros((51, N_FEATURES))
        prefix_sums(t, 1.0, x, 0, 50, t[25], anchor_x, 10.0, pre)
        return pre[50]

    near = x[25].copy()
    near[2] += 1e-4 * unit  # one quantum off on the static axis
    assert not off_anchor(sums_about(near), near)
    near[1] = 0.0
    assert not off_anchor(sums_about(near), near)
    for far in (1e6, 1e9):
        absurd = x[25].copy()
        absurd[0] += far * unit
        assert off_anchor(sums_about(absurd), absurd), far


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


def test_a_step_of_exactly_max_gap_does_not_split_and_a_longer_one_does():
    t = np.array([0, 10, 20, 30, 40, 50], dtype=np.int64) * 1_000_000  # 10 ms steps, int ns: exact
    t2 = t.copy()
    t2[3:] += 1  # one step of 10 ms + 1 ns
    p, q = np.zeros((6, 3)), np.tile([1.0, 0, 0, 0], (6, 1))
    assert posedot.estimate(t, p, q, window=1.0, max_gap=0.01).n.tolist() == [6] * 6
    assert posedot.estimate(t2, p, q, window=1.0, max_gap=0.01).n.tolist() == [3] * 6


def test_dropouts_carry_no_pose_in_the_output():
    t, p, q = _poses(n=50)
    valid = np.ones(50, bool)
    valid[20] = False
    est = posedot.estimate(t, p, q, valid=valid)
    assert np.isnan(est.p[20]).all() and np.isnan(est.q[20]).all() and not est.valid[20]
    np.testing.assert_array_equal(est.p[valid], p[valid])


@pytest.mark.parametrize("max_gap", [0, 0.0, -1.0, float("nan"), float("inf")])
def test_max_gap_must_be_a_positive_finite_number(max_gap):
    t, p, q = _poses(n=20)
    with pytest.raises(ValueError, match="max_gap"):
        posedot.estimate(t, p, q, max_gap=max_gap)


def test_streaming_goes_on_after_a_refused_sample_in_a_batch():
    """A NaN time, and a malformed sample (the per-sample path), each refused; the samples after them taken."""
    t, p, q = _poses(n=20)
    s = posedot.StreamingEstimator(mode="causal")
    tt = t.copy()
    tt[5] = np.nan
    up = s.push_many(tt, p, q)
    assert [r.index for r in up.rejected] == [5] and len(up.estimates) == 19
    s = posedot.StreamingEstimator(mode="causal")
    mixed = [float(v) for v in t[:10]]
    mixed[3] = "noon"
    up = s.push_many(mixed, p[:10], q[:10])
    assert [r.index for r in up.rejected] == [3] and len(up.estimates) == 9


def test_integer_ns_through_the_per_sample_path():
    """Lists of Python ints with one malformed sample go sample by sample: every int in int64 is taken."""
    t_ns = [1_700_000_000_000_000_000 + 10_000_000 * k for k in range(8)]
    t_ns[4] = None
    p, q = np.zeros((8, 3)), np.tile([1.0, 0, 0, 0], (8, 1))
    up = posedot.StreamingEstimator(mode="causal").push_many(t_ns, p, q)
    assert [r.index for r in up.rejected] == [4] and up.estimates.t.tolist() == [x for x in t_ns if x is not None]


def test_the_one_pass_check_agrees_with_the_full_one():
    """validation's fast path says True exactly for arrays the full check accepts."""
    from posedot.validation import QUAT_NORM_TOLERANCE, _all_good

    t, p, q = _poses(n=30)
    present = np.ones(30, bool)
    out = np.empty_like(q)
    assert _all_good(t, p, q, present, QUAT_NORM_TOLERANCE, out)
    np.testing.assert_allclose(out, q / np.linalg.norm(q, axis=1)[:, None], rtol=0, atol=1e-15)
    bad = {
        "time not increasing": (lambda a, b, c: a.__setitem__(7, a[6])),
        "time inf": (lambda a, b, c: a.__setitem__(29, np.inf)),
        "position nan": (lambda a, b, c: b.__setitem__((3, 1), np.nan)),
        "quaternion far from unit": (lambda a, b, c: c.__setitem__(4, c[4] * 1.5)),
    }
    for name, spoil in bad.items():
        tt, pp, qq = t.copy(), p.copy(), q.copy()
        spoil(tt, pp, qq)
        assert not _all_good(tt, pp, qq, present, QUAT_NORM_TOLERANCE, out), name
        with pytest.raises(InvalidPose):
            posedot.estimate(tt, pp, qq)
