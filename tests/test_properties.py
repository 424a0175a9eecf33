"""Invariants: world-frame rotation, time offset and quaternion sign flips leave body-frame outputs unchanged."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth

from helpers import noisy

BODY = ("v", "omega", "a", "alpha")
# Invariance holds to rounding: compare at 1e-9 of each quantity's scale.
TOL = 1e-9


def _case(seed, n=300, rate=200.0):
    t = jittered_times(n, rate, seed=seed)
    tr = truth(t)
    p, q = noisy(tr, 1e-3, 0.2, seed=seed)
    return t, p, q


def _assert_same(e1, e2, names=BODY):
    assert np.array_equal(e1.valid, e2.valid)
    for k in names:
        a, b = getattr(e1, k), getattr(e2, k)
        scale = np.nanmax(np.abs(a))
        assert np.nanmax(np.abs(a - b)) <= TOL * scale, k
        sa, sb = getattr(e1, "sigma_" + k, None), getattr(e2, "sigma_" + k, None)
        if sa is not None:
            assert np.nanmax(np.abs(sa - sb)) <= 1e-6 * np.nanmax(sa), "sigma_" + k


unit_vectors = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: 0.1 < np.linalg.norm(v))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 1000),
    axis=unit_vectors,
    angle=st.floats(-np.pi, np.pi),
    shift=st.tuples(*[st.floats(-100, 100)] * 3),
    mode=st.sampled_from(["centered", "causal"]),
)
def test_world_rotation_and_translation(seed, axis, angle, shift, mode):
    t, p, q = _case(seed)
    r0 = quat.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * angle)
    p2 = quat.rotate(np.broadcast_to(r0, q.shape), p) + np.asarray(shift)
    q2 = quat.multiply(np.broadcast_to(r0, q.shape), q)
    e1 = posedot.estimate(t, p, q, window=0.05, mode=mode)
    e2 = posedot.estimate(t, p2, q2, window=0.05, mode=mode)
    _assert_same(e1, e2)
    # world-frame outputs rotate with the world
    ok = e1.valid
    np.testing.assert_allclose(
        e2.v_world[ok], quat.rotate(np.broadcast_to(r0, (ok.sum(), 4)), e1.v_world[ok]), atol=1e-9 * np.abs(e1.v_world[ok]).max()
    )


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), flips=st.floats(0.0, 1.0), mode=st.sampled_from(["centered", "causal"]))
def test_quaternion_sign_flips(seed, flips, mode):
    t, p, q = _case(seed)
    rng = np.random.default_rng(seed)
    q2 = q * np.where(rng.random(len(q)) < flips, -1.0, 1.0)[:, None]
    _assert_same(posedot.estimate(t, p, q, window=0.05, mode=mode), posedot.estimate(t, p, q2, window=0.05, mode=mode))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), offset_s=st.integers(-10**9, 2 * 10**9), mode=st.sampled_from(["centered", "causal"]))
def test_time_offset_float_seconds(seed, offset_s, mode):
    # times on a 2^-16 s grid are exact at any epoch up to 2^32 s, so a shift by whole
    # seconds is exact and the results must agree to rounding. The grid keeps every
    # sample >= 3 µs from a window edge (0.025 s is 1638.4 steps), beyond the edge
    # resolution at 2e9 s (1e-6 s), where a finer grid would hold ties.
    t, p, q = _case(seed)
    t = np.round(t * 2**16) / 2**16
    _assert_same(
        posedot.estimate(t, p, q, window=0.05, mode=mode),
        posedot.estimate(t + float(offset_s), p, q, window=0.05, mode=mode),
        BODY + ("v_world", "a_world"),
    )


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), offset_ns=st.integers(-(2**62) + 10**10, 2**62 - 10**10), mode=st.sampled_from(["centered", "causal"]))
def test_time_offset_int_nanoseconds(seed, offset_ns, mode):
    t, p, q = _case(seed)
    # whole µs: no difference lands 1 ns past an edge, where ns (resolution 1 ns) and float s differ
    t_ns = np.round(t * 1e6).astype(np.int64) * 1000
    e_float = posedot.estimate(t_ns * 1e-9, p, q, window=0.05, mode=mode)
    e_ns = posedot.estimate(t_ns + offset_ns, p, q, window=0.05, mode=mode)
    _assert_same(e_float, e_ns, BODY + ("v_world", "a_world"))
    assert e_ns.t.dtype == np.int64 and np.array_equal(e_ns.t, t_ns + offset_ns)


def test_unix_epoch_matches_zero_epoch():
    # the example: timestamps around 1.7e9 s vs the same shifted to 0
    t, p, q = _case(7, n=2000, rate=1024.0)
    t = np.round(t * 2**16) / 2**16  # see test_time_offset_float_seconds
    e0 = posedot.estimate(t - t[0], p, q, window=0.1)
    e1 = posedot.estimate(t - t[0] + 1_700_000_000.0, p, q, window=0.1)
    _assert_same(e0, e1, BODY + ("v_world", "a_world"))


def test_quaternion_helpers_are_consistent():
    rng = np.random.default_rng(3)
    q = quat.from_rotvec(rng.normal(size=(50, 3)))
    ident = quat.multiply(q, quat.conjugate(q))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (50, 1)), rtol=0, atol=1e-12)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(quat.rotate(quat.conjugate(q), quat.rotate(q, v)), v, rtol=0, atol=1e-12)
