"""σ is calibrated: on white noise of known size, the errors' spread matches the predicted σ."""

import numpy as np
import pytest

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth

from helpers import noisy

# window: measured within 3.7 % (model bias and overlapping windows leave a few %), ±8 % is safe; the
# smoother: measured 0.95-1.03, ±10 %; adaptive (its switches included): 0.91-1.03, ±15 %. n counts the samples of a window, or (smoother) of the segment so far.
METHODS = {"window": ({"window": 0.1}, 20, 0.08), "smoother": ({"method": "smoother", "smoothing": (0.012, 0.007)}, 300, 0.10),
           "adaptive": ({"method": "smoother"}, 300, 0.15)}


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("noise", [(1e-3, 0.3), (2e-4, 1.0)])
def test_sigma_is_calibrated(method, mode, noise):
    settings, least_n, tolerance = METHODS[method]
    t = jittered_times(12000, 300.0, seed=21)
    tr = truth(t, speed=0.5)
    p, q = noisy(tr, noise[0], noise[1], seed=22, flip=0.3)
    est = posedot.estimate(t, p, q, mode=mode, **settings)
    ok = est.valid & (est.n > least_n)
    for k in ("v", "omega", "a", "alpha"):
        err = (getattr(est, k) - tr[k])[ok]
        sigma = getattr(est, "sigma_" + k)[ok]
        ratio = err.std(axis=0) / np.sqrt((sigma**2).mean(axis=0))
        assert np.all(np.abs(ratio - 1) < tolerance), (k, ratio)


@pytest.mark.parametrize("mode,n", [("centered", 7), ("causal", 6)])
def test_sigma_is_calibrated_at_small_n(mode, n):
    """n - 3 residual degrees of freedom: at n = 6-7 a 1/n in place of 1/(n-3) is 24-29 % off.

    Constant world acceleration and a constant orientation are exact in the model, so the
    errors are the noise's alone; 60k windows put the ratio within 0.5 % (measured).
    """
    rng = np.random.default_rng(5)
    t = jittered_times(60000, 200.0, seed=4)
    acc, vel0 = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.2, -0.3])
    p = 0.5 * acc * t[:, None] ** 2 + vel0 * t[:, None] + 1e-3 * rng.standard_normal((len(t), 3))
    q0 = np.tile(quat.from_rotvec(np.array([0.3, 0.2, -0.1])), (len(t), 1))
    q = quat.multiply(q0, quat.from_rotvec(np.deg2rad(0.5) * rng.standard_normal((len(t), 3))))
    est = posedot.estimate(t, p, q, window_samples=n, mode=mode)
    ok = est.valid & (est.n == n)
    assert ok.sum() > 59000
    truth_body = {
        "v": quat.rotate_inverse(q0[ok], acc * t[ok, None] + vel0),
        "omega": np.zeros((ok.sum(), 3)),
        "a": quat.rotate_inverse(q0[ok], np.broadcast_to(acc, (ok.sum(), 3))),
        "alpha": np.zeros((ok.sum(), 3)),
    }
    for k, ref in truth_body.items():
        err = getattr(est, k)[ok] - ref
        ratio = err.std(axis=0) / np.sqrt((getattr(est, "sigma_" + k)[ok] ** 2).mean(axis=0))
        assert np.all(np.abs(ratio - 1) < 0.05), (k, ratio)


def test_sigma_is_zero_for_noise_free_quadratics():
    t = jittered_times(300, 100.0, seed=23)
    p = 0.5 * t[:, None] ** 2 * np.array([1.0, 2.0, 3.0])
    q = np.tile([1.0, 0, 0, 0], (len(t), 1))
    est = posedot.estimate(t, p, q, window=0.2)
    ok = est.valid & (est.n > 3)
    assert np.nanmax(est.sigma_v[ok]) < 1e-6 and np.nanmax(est.sigma_omega[ok]) < 1e-9


def _skew(u):
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def _solve_reference(y, u, q):
    """The window solution in matrix form, as the docstrings of posedot.solve and posedot.uncertainty
    state it: least squares on the 7 channels, the body frame, then σ by first-order propagation."""
    A = np.stack([np.ones_like(u), u, u * u], axis=1)
    beta, *_ = np.linalg.lstsq(A, y, rcond=None)
    n = len(u)
    res = y - A @ beta
    cov = res.T @ res / (n - 3)
    Ginv = np.linalg.inv(A.T @ A)
    w, x, yq, z = q
    R = np.array([[1 - 2 * (yq * yq + z * z), 2 * (x * yq - w * z), 2 * (x * z + w * yq)],
                  [2 * (x * yq + w * z), 1 - 2 * (x * x + z * z), 2 * (yq * z - w * x)],
                  [2 * (x * z - w * yq), 2 * (yq * z + w * x), 1 - 2 * (x * x + yq * yq)]])
    E = np.array([[-x, w, z, -yq], [-yq, -z, w, x], [-z, yq, -x, w]])
    v, a_reg = R.T @ beta[1, :3], 2 * R.T @ beta[2, :3]
    om, al = 2 * E @ beta[1, 3:], 4 * E @ beta[2, 3:]
    z0, z0dd = q @ beta[1, 3:], 2 * q @ beta[2, 3:]
    c11, c22, c12, c10, c20 = Ginv[1, 1], 4 * Ginv[2, 2], 2 * Ginv[1, 2], Ginv[0, 1], 2 * Ginv[0, 2]
    th = 4 * E @ cov[3:, 3:] @ E.T
    pb = R.T @ cov[:3, :3] @ R
    V, W = _skew(v), _skew(om)
    J, Ja = 0.5 * W - z0 * np.eye(3), 0.5 * _skew(al) - z0dd * np.eye(3)
    K = _skew(a_reg) + V @ J - W @ V
    d = np.diag
    var_v = d(pb) * c11 + d(V @ th @ V.T)
    var_om = d(th) * c11 + d(J @ th @ J.T) + 2 * c10 * d(J @ th)
    var_al = d(th) * c22 + d(Ja @ th @ Ja.T) + 2 * c20 * d(Ja @ th)
    var_a = (d(pb) * c22 + d(W @ pb @ W.T) * c11 - 2 * c12 * d(W @ pb) + d(V @ th @ V.T) * c11
             + d(K @ th @ K.T) + 2 * c10 * d(V @ th @ K.T))
    a = a_reg - np.cross(om, v)
    sig = [np.sqrt(np.maximum(var, 0)) for var in (var_v, var_om, var_a, var_al)]
    return np.concatenate([v, om, a, al, beta[1, :3], 2 * beta[2, :3], *sig])


def test_the_compiled_solution_equals_its_matrix_form():
    """posedot.solve writes every term out in scalars; here each window is solved again with numpy's
    least squares and the σ formulas in matrix form (h = 1, times about the target). 1e-9 of scale."""
    from posedot.layout import N_FEATURES, N_OUT
    from posedot.regression import direct_sums
    from posedot.solve import solve_windows

    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(4, 40))
        u = np.sort(rng.uniform(-1, 1, n))
        rates = rng.normal(0, 3, (3, 3))
        p = rates[0] + np.outer(u, rates[1]) + np.outer(u * u, rates[2]) + rng.normal(0, 0.01, (n, 3))
        axis = rng.normal(0, 1, 3) + np.outer(u, rng.normal(0, 2, 3)) + rng.normal(0, 0.01, (n, 3))
        q = quat.from_rotvec(axis)
        q *= np.sign(q @ q[n // 2])[:, None]
        x = np.concatenate([p, q], axis=1)
        i = n // 2
        keys = u - u[i]
        sums = np.empty((1, N_FEATURES))
        direct_sums(keys, 1.0, x, 0, n, i, 1.0, sums[0], np.empty(7))
        out = np.empty((1, N_OUT))
        solve_windows(sums, np.zeros(1), x[i:i + 1, 3:].copy(), 1.0, 3, out)
        ref = _solve_reference(x - x[i], keys, x[i, 3:])
        got = out[0, :-1]
        for k in range(10):  # each output's 3 components against that output's scale
            r, g = ref[3 * k:3 * k + 3], got[3 * k:3 * k + 3]
            assert np.max(np.abs(g - r)) <= 1e-9 * max(np.max(np.abs(r)), 1e-12), (trial, k, g, r)
        assert out[0, -1] == 1.0
