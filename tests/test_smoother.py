"""method="smoother": exact within its model, streaming equal to batch, gaps, lag, invariances (σ: test_uncertainty)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import posedot
from posedot import quaternion as quat
from posedot.smoother import MultiSmoother
from posedot.smoother_settings import DEFAULT_SMOOTHING
from posedot.synthetic import jittered_times, truth

from helpers import noisy

BODY = ("v", "omega", "a", "alpha")
FIXED = DEFAULT_SMOOTHING  # the default is adaptive, starting there
AXIS = np.array([1.0, 2.0, 2.0]) / 3


def _in_model(t):
    """Cubic position and a fixed-axis rotation by a cubic angle: constant jerk, exactly the smoother's model."""
    p = np.stack([0.3 + 0.5 * t - 0.2 * t**2 + 0.1 * t**3, -0.1 * t + 0.4 * t**2, 1.0 + 0.05 * t**3], axis=1)
    ang, rate, acc = 0.2 + 0.3 * t + 0.5 * t**2 - 0.1 * t**3, 0.3 + t - 0.3 * t**2, 1.0 - 0.6 * t
    q = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * AXIS], axis=1)
    v_world = np.stack([0.5 - 0.4 * t + 0.3 * t**2, -0.1 + 0.8 * t, 0.15 * t**2], axis=1)
    a_world = np.stack([-0.4 + 0.6 * t, 0.8 + 0 * t, 0.3 * t], axis=1)
    omega, alpha = rate[:, None] * AXIS, acc[:, None] * AXIS
    v = quat.rotate_inverse(q, v_world)
    a = quat.rotate_inverse(q, a_world) - np.cross(omega, v)
    return p, q, {"v": v, "omega": omega, "a": a, "alpha": alpha, "v_world": v_world, "a_world": a_world}


def _worst(est, ref, rows):
    return {k: float(np.max(np.abs(getattr(est, k)[rows] - ref[k][rows])) / np.max(np.abs(ref[k][rows]))) for k in ref}


@pytest.mark.parametrize("smoothing", [FIXED, None])
@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("ns", [False, True])
def test_converges_to_the_truth_as_the_noise_goes_to_zero(mode, ns, smoothing):
    t = jittered_times(1500, 250.0, seed=3)
    keys = np.round(t * 1e9).astype(np.int64) if ns else t
    p0, q0, ref = _in_model(keys * 1e-9 if ns else t)  # the poses at the times as given
    worst = []
    for noise in (1e-4, 1e-6, 1e-8, 0.0):
        rng = np.random.default_rng(7)
        p = p0 + noise * rng.standard_normal(p0.shape)
        q = quat.multiply(q0, quat.from_rotvec(noise * rng.standard_normal((len(t), 3))))
        est = posedot.estimate(keys, p, q, method="smoother", mode=mode, smoothing=smoothing)
        rows = np.flatnonzero(est.valid)[50:]
        worst.append(max(_worst(est, ref, rows).values()))
    # the error falls with the noise (100x less noise: over 30x less error); at none, what is left is the
    # diffuse start's prior (its weight 1/DIFFUSE = 1e-6 of the data's), fading (measured 2.3e-7)
    assert worst[1] < worst[0] / 30 and worst[2] < worst[1] / 30, worst
    assert worst[3] < 1e-6, worst


def _awkward(ns: bool, seed: int = 5):
    """Jittered poses with sign flips, a dropout of 10 poses and a gap of 0.5 s."""
    t = jittered_times(1400, 285.714, seed=seed)
    t[900:] += 0.5
    tr = truth(t, speed=0.8)
    p, q = noisy(tr, 3e-4, 0.2, seed=seed, flip=0.3)
    valid = np.ones(len(t), bool)
    valid[400:410] = False
    keys = np.round((1.7e9 + t) * 1e9).astype(np.int64) if ns else t
    return keys, p, q, valid


@pytest.mark.parametrize("smoothing", [FIXED, None])
@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("ns", [False, True])
def test_streaming_equals_batch(mode, ns, smoothing):
    keys, p, q, valid = _awkward(ns)
    ref = posedot.estimate(keys, p, q, method="smoother", mode=mode, valid=valid, smoothing=smoothing)
    s = posedot.StreamingEstimator(method="smoother", mode=mode, smoothing=smoothing)
    parts = []
    for i in range(len(keys)):
        parts.append(s.gap() if not valid[i] else s.push(keys[i].item(), p[i], q[i]).estimates)
    parts.append(s.flush())
    got = posedot.Estimates.concat(parts, s.window, mode, method="smoother")
    assert np.array_equal(got.t, keys[valid])
    assert np.array_equal(got.valid, ref.valid[valid]) and np.array_equal(got.n, ref.n[valid])
    for k in BODY + ("v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha"):
        a, b = getattr(ref, k)[valid], getattr(got, k)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        assert np.nanmax(np.abs(a - b)) <= 1e-9 * np.nanmax(np.abs(a)), k


def test_the_frozen_pass_in_two_stacks_equals_the_rts_recursion():
    """The O(1) frozen backward sum (suffix sums and a newer sum) gives what e_{j-1} = G (K ν_j + e_j) gives from
    m back to k, for windows that grow, shrink and slide, across several splits (white-box: both kernels on one
    state)."""
    from posedot.smoother_back import _back_frozen, _back_full
    from posedot.smoother_kernel import I_END, I_NEXT, I_STEADY

    t = jittered_times(3000, 285.7, jitter=0.1, seed=3)
    tr = truth(t, speed=2.0)
    p, q = noisy(tr, 1e-4, 0.05, seed=4)
    engine = MultiSmoother(1, lag=1.5, smoothing=FIXED)  # every pose pending: the ring holds a long frozen stretch
    engine.push(np.zeros(len(t), np.int64), t, p, q)
    ring, slot_f, slot_i, ctab = engine._ring, engine._slot_f, engine._slot_i, engine._ctab
    first, end = int(slot_i[0, I_NEXT]), int(slot_i[0, I_END])
    assert end - first > 300 and slot_i[0, I_STEADY] > 400
    rng = np.random.default_rng(5)
    work_a, work_b = np.zeros_like(engine._work), np.zeros_like(engine._work)
    m, checked = first + 40, 0
    for k in range(first, first + 250):
        m = min(max(m, k) + int(rng.integers(0, 3)), end - 1)  # m never moves back, as the kernel's never does
        _back_frozen(0, k, m, ring, slot_f, slot_i, ctab, work_a)
        _back_full(0, k, m, ring, work_b)
        for chain, rows in ((10, (1, 2)), (11, (0, 1, 2))):
            got, ref = work_a[chain][list(rows), :3], work_b[chain][list(rows), :3]
            scale = max(np.abs(ref).max(), 1e-300)
            assert np.abs(got - ref).max() <= 1e-12 * scale, (k, m, chain)
        checked += 1
    assert checked == 250


@pytest.mark.parametrize("smoothing", [FIXED, None])
def test_many_bodies_interleaved_equal_each_alone_and_the_ring_grows(smoothing):
    bodies = [_awkward(False, seed=s) for s in (1, 2, 3)]
    engine = MultiSmoother(3, capacity=2, smoothing=smoothing)  # far too small for the lag: it must grow, exactly
    order = np.argsort(np.concatenate([k for k, *_ in bodies]), kind="stable")
    slots = np.repeat(np.arange(3), [len(k) for k, *_ in bodies])[order]
    cat = [np.concatenate([b[i] for b in bodies])[order] for i in range(4)]
    out_slots, est, codes = engine.push(slots, *cat)
    rest_slots, rest, _ = engine.flush()
    assert not codes.any()
    all_slots = np.concatenate([out_slots, rest_slots])
    every = posedot.Estimates.concat([est, rest], est.window, "centered", method="smoother")
    for b, (keys, p, q, valid) in enumerate(bodies):
        ref = posedot.estimate(keys, p, q, method="smoother", valid=valid, smoothing=smoothing)
        mine = every.take(np.flatnonzero(all_slots == b))
        assert np.array_equal(mine.t, keys[valid])
        for k in BODY:  # the batch normalises q first: rounding apart
            want = getattr(ref, k)[valid]
            np.testing.assert_allclose(getattr(mine, k), want, rtol=0, atol=1e-9 * np.nanmax(np.abs(want)), equal_nan=True)


@pytest.mark.parametrize("smoothing", [FIXED, None])
def test_a_gap_or_a_dropout_restarts_it(smoothing):
    keys, p, q, valid = _awkward(False)
    whole = posedot.estimate(keys, p, q, method="smoother", valid=valid, smoothing=smoothing)
    for lo, hi in ((0, 400), (410, 900), (900, len(keys))):  # the pieces between the dropout and the gap
        alone = posedot.estimate(keys[lo:hi], p[lo:hi], q[lo:hi], method="smoother", smoothing=smoothing)
        for k in BODY:
            np.testing.assert_allclose(getattr(whole, k)[lo:hi], getattr(alone, k), rtol=0, atol=1e-12, equal_nan=True)
        assert np.array_equal(whole.valid[lo:hi], whole.n[lo:hi] >= 5)  # n: the samples from the start to the lag's end
        assert whole.n[lo] == 1 + np.sum(keys[lo + 1:hi] <= keys[lo] + 0.06)


@pytest.mark.parametrize("smoothing", [FIXED, None])
def test_no_estimate_uses_a_pose_more_than_lag_later_and_each_comes_out_then(smoothing):
    t = jittered_times(600, 200.0, seed=8)
    tr = truth(t)
    p, q = noisy(tr, 3e-4, 0.2, seed=8)
    lag = 0.05  # and max_lag = lag: the adaptive lag stays fixed too
    ref = posedot.estimate(t, p, q, method="smoother", lag=lag, max_lag=lag, smoothing=smoothing)
    k = 300
    later = t > t[k] + lag
    p2, q2 = p.copy(), q.copy()
    p2[later] += 0.3  # a jump after the lag: pose k's estimate must not move
    q2[later] = quat.multiply(q2[later], quat.from_rotvec(np.array([0.5, 0.0, 0.0])))
    moved = posedot.estimate(t, p2, q2, method="smoother", lag=lag, max_lag=lag, smoothing=smoothing)
    for f in BODY:
        assert np.array_equal(getattr(ref, f)[: k + 1], getattr(moved, f)[: k + 1]), f
    s = posedot.StreamingEstimator(method="smoother", lag=lag, max_lag=lag, smoothing=smoothing)
    for i in range(len(t)):
        out = s.push(float(t[i]), p[i], q[i]).estimates
        assert all(t[i] > tk + lag for tk in out.t)  # emitted once a pose past its lag arrives...
        assert s.pending == int(np.sum((t[: i + 1] >= t[i] - lag)))  # ...and not later


@settings(max_examples=25, deadline=None)
@given(rotvec=st.lists(st.floats(-3, 3), min_size=3, max_size=3), shift_ns=st.integers(-10**12, 10**12),
       flips=st.integers(0, 2**31), smoothing=st.sampled_from([FIXED, None]))
def test_world_rotation_time_shift_and_signs_leave_the_body_frame_outputs(rotvec, shift_ns, flips, smoothing):
    t = jittered_times(400, 250.0, seed=9)
    tr = truth(t, speed=0.7)
    p, q = noisy(tr, 3e-4, 0.2, seed=9)
    keys = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    ref = posedot.estimate(keys, p, q, method="smoother", smoothing=smoothing)
    r = quat.from_rotvec(np.array(rotvec))
    signs = np.where((flips >> (np.arange(len(t)) % 31)) & 1, -1.0, 1.0)[:, None]
    p2 = quat.rotate(np.tile(r, (len(t), 1)), p) + np.array([1.0, -2.0, 0.5])
    q2 = quat.multiply(np.tile(r, (len(t), 1)), q) * signs
    got = posedot.estimate(keys + shift_ns, p2, q2, method="smoother", smoothing=smoothing)
    for k in BODY + ("sigma_v", "sigma_omega", "sigma_a", "sigma_alpha"):
        a, b = getattr(ref, k), getattr(got, k)
        assert np.nanmax(np.abs(a - b)) <= 1e-9 * np.nanmax(np.abs(a)) + 1e-12, k


@pytest.mark.parametrize("kw,msg", [
    ({"method": "kalman"}, "method must be"),
    ({"method": "smoother", "window": 0.1}, "not window"),
    ({"lag": 0.05}, "apply to method='smoother'"),
    ({"max_lag": 0.3}, "apply to method='smoother'"),
    ({"method": "smoother", "lag": 0.1, "max_lag": 0.05}, r"max_lag must be a number of seconds >= lag \(0.1\)"),
    ({"method": "smoother", "max_lag": float("nan")}, "max_lag must be"),
    ({"method": "smoother", "lag": -1}, "lag must be"),
    ({"method": "smoother", "smoothing": (0.01,)}, "two time scales"),
    ({"method": "smoother", "smoothing": (0.01, 0.0)}, "orientation must be a positive"),
    ({"method": "smoother", "smoothing": "auto"}, "or 'adaptive', not 'auto'"),
    ({"method": "smoother", "min_samples": 4}, "at least 5|>= 5"),
])
def test_bad_settings_are_named(kw, msg):
    t = np.arange(20) / 100.0
    with pytest.raises(ValueError, match=msg):
        posedot.estimate(t, np.zeros((20, 3)), np.tile([1.0, 0, 0, 0], (20, 1)), **kw)


def test_an_absurd_pose_restarts_it_instead_of_spoiling_the_segment():
    """A corrupt value (1e200 m) or a ghost jump (2 m in 5 ms, 2e4 σ of 0.1 mm noise): that pose is a segment of
    its own, so it is invalid, the poses before and after are estimated as the two pieces alone would be, and
    nothing non-finite is valid."""
    t = np.arange(600) / 200.0
    tr = truth(t)
    p, q = noisy(tr, 1e-4, 0.05, seed=4)
    before = posedot.estimate(t[:300], p[:300], q[:300], method="smoother")
    after = posedot.estimate(t[301:], p[301:], q[301:], method="smoother")
    for jump in (1e200, 2.0):
        bad = p.copy()
        bad[300, 0] += jump
        est = posedot.estimate(t, bad, q, method="smoother")
        assert not est.valid[300] and np.isfinite(est.v[est.valid]).all() and np.isfinite(est.sigma_a[est.valid]).all()
        for k in BODY + ("sigma_v", "sigma_a"):
            np.testing.assert_allclose(getattr(est, k)[:300], getattr(before, k), rtol=1e-12, atol=1e-15, err_msg=k)
            np.testing.assert_allclose(getattr(est, k)[301:], getattr(after, k), rtol=1e-12, atol=1e-15, err_msg=k)


def test_times_must_keep_increasing_across_a_dropout_and_a_flush():
    s = posedot.StreamingEstimator(method="smoother")
    q = [1.0, 0.0, 0.0, 0.0]
    for i in range(10):
        assert not s.push(0.01 * i, [0.0, 0.0, 0.0], q).rejected
    s.gap()
    assert [r.reason for r in s.push(0.05, [0.0, 0.0, 0.0], q).rejected] == ["non_increasing_time"]
    s.flush()
    assert [r.reason for r in s.push(0.09, [0.0, 0.0, 0.0], q).rejected] == ["non_increasing_time"]
    assert not s.push(0.2, [0.0, 0.0, 0.0], q).rejected


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.floats(1e-9, 10.0), min_size=1, max_size=80),
       values=st.lists(st.floats(-1e300, 1e300, allow_nan=False), min_size=7, max_size=7),
       bodies=st.integers(1, 3), seed=st.integers(0, 2**31), smoothing=st.sampled_from([FIXED, None]))
def test_any_finite_input_gives_one_estimate_per_pose_and_only_finite_valid_ones(steps, values, bodies, seed, smoothing):
    """Fuzz: wild steps (1 ns to 10 s), wild positions, random rotations, interleaved bodies, dropouts."""
    rng = np.random.default_rng(seed)
    n = len(steps)
    t = np.cumsum(steps)
    p = np.array(values[:3]) * rng.standard_normal((n, 3)) ** 3
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    slots = rng.integers(0, bodies, n)
    valid = rng.random(n) > 0.1
    engine = MultiSmoother(bodies, lag=float(abs(values[3]) % 0.2), capacity=2, smoothing=smoothing)
    got, est, codes = engine.push(slots, t, np.nan_to_num(p), q, valid)
    rest_slots, rest, _ = engine.flush()
    every = posedot.Estimates.concat([est, rest], est.window, "centered", method="smoother")
    accepted = valid & (codes == 0)
    assert len(every) == accepted.sum()  # every accepted pose has its estimate, once
    rows = np.concatenate([getattr(every, k) for k in BODY + ("v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a",
                                                                 "sigma_alpha")], axis=1)
    assert np.isfinite(rows[every.valid]).all() and np.isnan(rows[~every.valid]).all()
