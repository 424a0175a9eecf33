"""posedot against a literal transcription of the paper's Algorithms 1-3 (posedot.paper)."""

import numpy as np
import pytest

import posedot
from posedot import paper as oracle
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth

from helpers import rel_err

# Paper-exact means: max |difference| <= 1e-9 * max |value| over the sequence.
TOL = 1e-9


def _poses(n=800, rate=250.0, seed=0, speed=1.0, noise=True):
    t = jittered_times(n, rate, seed=seed)
    tr = truth(t, speed)
    rng = np.random.default_rng(seed)
    p, q = tr["p"], tr["q"]
    if noise:  # noise makes every window's fit non-trivial
        p = p + 1e-3 * rng.standard_normal(p.shape)
        q = quat.multiply(q, quat.from_rotvec(0.005 * rng.standard_normal((n, 3))))
    return t, p, quat.make_continuous(q)


@pytest.mark.parametrize("window", [0.02, 0.1, 0.3])
@pytest.mark.parametrize("seed", [0, 1])
def test_centered_equals_literal_transcription(window, seed):
    t, p, q = _poses(seed=seed)
    est = posedot.estimate(t, p, q, window=window)
    T = [(tuple(p[i]), tuple(q[i]), float(t[i])) for i in range(len(t))]
    ref = oracle.pose_time_sequence_regression(T, window)
    assert est.valid.all()
    for k, name in enumerate(("v", "omega", "a", "alpha")):
        r = np.array([row[k] for row in ref])
        assert rel_err(r, getattr(est, name)) <= TOL, name


def test_world_derivatives_equal_algorithm_1():
    t, p, q = _poses(n=400)
    est = posedot.estimate(t, p, q, window=0.08)
    T = [(tuple(p[i]), tuple(q[i]), float(t[i])) for i in range(len(t))]
    ref = oracle.world_derivatives(T, 0.08)
    v_ref = np.array([[c[0] for c in row] for row in ref])
    a_ref = np.array([[c[1] for c in row] for row in ref])
    assert rel_err(v_ref, est.v_world) <= TOL
    assert rel_err(a_ref, est.a_world) <= TOL


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # oracle on 1-sample windows
def test_causal_equals_literal_transcription_with_causal_window():
    t, p, q = _poses(n=500, seed=3)
    est = posedot.estimate(t, p, q, window=0.06, mode="causal")
    T = [(tuple(p[i]), tuple(q[i]), float(t[i])) for i in range(len(t))]
    ref = oracle.causal_regression(T, 0.06)
    ok = est.n >= 3
    assert est.valid[ok].all() and not est.valid[~ok].any()
    for k, name in enumerate(("v", "omega", "a", "alpha")):
        r = np.array([row[k] for row in ref])[ok]
        assert rel_err(r, getattr(est, name)[ok]) <= TOL, name


def test_window_counts_follow_the_paper_interval():
    t, p, q = _poses(n=300)
    est = posedot.estimate(t, p, q, window=0.05)
    counts = [int(np.sum((t >= ti - 0.025) & (t <= ti + 0.025))) for ti in t]
    assert est.n.tolist() == counts
