"""σ is calibrated: on white noise of known size, the errors' spread matches the predicted σ."""

import numpy as np
import pytest

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth

from helpers import noisy

# window: measured within 3.7 % (model bias and overlapping windows leave a few %), ±8 % is safe; the
# smoother: measured 0.95-1.03, ±10 %. n counts the samples of a window, or (smoother) of the segment so far.
METHODS = {"window": ({"window": 0.1}, 20, 0.08), "smoother": ({"method": "smoother"}, 300, 0.10)}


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
