"""posedot against exact derivatives of analytic trajectories."""

import numpy as np
import pytest

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth


def test_quadratic_translation_is_exact():
    # x(t) quadratic is the model itself: every derivative is exact to rounding.
    t = jittered_times(500, 200.0, seed=4)
    v0, acc = np.array([0.5, -1.0, 2.0]), np.array([0.3, 0.2, -9.0])
    p = 1.0 + v0 * t[:, None] + 0.5 * acc * t[:, None] ** 2
    q0 = quat.from_rotvec(np.array([0.3, -0.2, 1.0]))
    q = np.tile(q0, (len(t), 1))
    for mode in ("centered", "causal"):
        est = posedot.estimate(t, p, q, window=0.05, mode=mode)
        assert est.valid[5:].all()
        ok = est.valid
        np.testing.assert_allclose(est.v_world[ok], v0 + acc * t[ok, None], rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.a_world[ok], np.broadcast_to(acc, (ok.sum(), 3)), rtol=0, atol=1e-7)
        np.testing.assert_allclose(est.v[ok], quat.rotate_inverse(q[ok], est.v_world[ok]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(est.omega[ok], 0.0, atol=1e-12)
        np.testing.assert_allclose(est.alpha[ok], 0.0, atol=1e-10)


def test_constant_rate_rotation_in_body_frame():
    # rotation about a fixed body axis at constant rate: omega is exact up to the
    # quaternion's non-polynomial terms, O((omega*dt)^2) of a relative error.
    t = jittered_times(1000, 1000.0, seed=5)
    w = np.array([0.5, -1.0, 3.0])
    q = quat.multiply(np.broadcast_to(quat.from_rotvec(np.array([1.0, 0.0, 0.0])), (len(t), 4)), quat.from_rotvec(w * t[:, None]))
    est = posedot.estimate(t, np.zeros((len(t), 3)), q, window=0.01)
    ok = est.valid
    np.testing.assert_allclose(est.omega[ok], np.broadcast_to(w, (ok.sum(), 3)), rtol=0, atol=1e-4 * np.linalg.norm(w))


@pytest.mark.parametrize("mode", ["centered", "causal"])
def test_error_shrinks_with_the_window_as_the_model_says(mode):
    # On a smooth trajectory (uniform sampling) the error of a constant-acceleration
    # fit is O(Δt²) for velocities, and for accelerations O(Δt²) centred, O(Δt)
    # causal; halving Δt must cut it accordingly. Windows of an odd number of
    # periods: Δt/2 falls between samples, so centred windows are symmetric (a
    # window one sample short on one side leaks the third derivative into a at
    # O(Δt/n), which does not shrink with Δt at a fixed rate).
    t = jittered_times(6000, 2000.0, jitter=0.0)
    tr = truth(t)
    interior = slice(400, -400)
    errs = {}
    for window in (0.0405, 0.0205):
        est = posedot.estimate(t, tr["p"], tr["q"], window=window, mode=mode)
        errs[window] = {k: np.abs(getattr(est, k) - tr[k])[interior].max() for k in ("v", "omega", "a", "alpha")}
    for k in ("v", "omega", "a", "alpha"):
        ratio = errs[0.0405][k] / errs[0.0205][k]
        second_order = mode == "centered" or k in ("v", "omega")
        assert ratio > (3.0 if second_order else 1.7), (k, ratio)
    # and the absolute accuracy at Δt = 0.02 s on this ~1 rad/s, ~1 m/s motion
    assert errs[0.0205]["v"] < 1e-3 and errs[0.0205]["omega"] < 1e-2


def test_body_frame_acceleration_is_derivative_of_body_velocity():
    t = jittered_times(4000, 1000.0, seed=7)
    tr = truth(t)
    est = posedot.estimate(t, tr["p"], tr["q"], window=0.02)
    # numerical d/dt of the estimated body velocity vs the estimated a
    dv = np.gradient(est.v, t, axis=0)
    inner = slice(50, -50)
    scale = np.abs(tr["a"]).max()
    assert np.abs(dv[inner] - est.a[inner]).max() < 0.02 * scale
    assert np.abs(est.a - tr["a"])[inner].max() < 0.02 * scale
