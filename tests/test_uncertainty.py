"""σ is calibrated: on white noise of known size, the errors' spread matches the predicted σ."""

import numpy as np
import pytest

import posedot
from helpers import noisy
from posedot.synthetic import jittered_times, truth


@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("noise", [(1e-3, 0.3), (2e-4, 1.0)])
def test_sigma_is_calibrated(mode, noise):
    t = jittered_times(12000, 300.0, seed=21)
    tr = truth(t, speed=0.5)
    p, q = noisy(tr, noise[0], noise[1], seed=22, flip=0.3)
    est = posedot.estimate(t, p, q, window=0.1, mode=mode)
    ok = est.valid & (est.n > 20)
    for k in ("v", "omega", "a", "alpha"):
        err = (getattr(est, k) - tr[k])[ok]
        sigma = getattr(est, "sigma_" + k)[ok]
        ratio = err.std(axis=0) / np.sqrt((sigma**2).mean(axis=0))
        # the bound: within ±25 %
        assert np.all(np.abs(ratio - 1) < 0.25), (k, ratio)


def test_sigma_is_zero_for_noise_free_quadratics():
    t = jittered_times(300, 100.0, seed=23)
    p = 0.5 * t[:, None] ** 2 * np.array([1.0, 2.0, 3.0])
    q = np.tile([1.0, 0, 0, 0], (len(t), 1))
    est = posedot.estimate(t, p, q, window=0.2)
    ok = est.valid & (est.n > 3)
    assert np.nanmax(est.sigma_v[ok]) < 1e-6 and np.nanmax(est.sigma_omega[ok]) < 1e-9
