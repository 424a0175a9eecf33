"""Many bodies in one compiled pass: the same estimates as one StreamingEstimator per body."""

import numpy as np
import pytest

import posedot
from posedot.multistream import PARALLEL_ROWS, REASONS, MultiStreamingEstimator
from posedot.synthetic import jittered_times, truth

from helpers import FIELDS, noisy, rel_err


def _bodies(k=5, n=400, seed=0):
    out = []
    for b in range(k):
        t = 1_700_000_000.0 + jittered_times(n, 200.0 + 40 * b, seed=seed + b)
        t[n // 2 :] += 0.3 * (b % 2)  # a gap in some bodies
        p, q = noisy(truth(t - t[0] + b), 3e-4, 0.1, seed=seed + b, flip=0.3)
        out.append((t, p, q))
    return out


@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("ns", [False, True])
@pytest.mark.parametrize("chunk,parallel", [(97, True), (5000, True), (5000, False)])  # 5000: one push, solved on all
def test_multi_equals_one_estimator_per_body(mode, ns, chunk, parallel):                # threads, or (the service's) on one
    bodies = _bodies()
    if ns:
        bodies = [(np.round(t * 1e9).astype(np.int64), p, q) for t, p, q in bodies]
    # interleave all bodies' poses in time order, with dropouts and bad samples mixed in
    rows = []
    for b, (t, p, q) in enumerate(bodies):
        for i in range(len(t)):
            rows.append((t[i], b, p[i], q[i], True))
    rows.sort(key=lambda r: r[0])
    rng = np.random.default_rng(1)
    stream = []
    for r in rows:
        stream.append(r)
        u = rng.random()
        if u < 0.02:
            stream.append((r[0] + (1 if ns else 1e-6), r[1], r[2], r[3] * 3, True))  # far from unit: rejected
        elif u < 0.03:
            stream.append((r[0], r[1], r[2], r[3], True))  # repeated time: rejected
    multi = MultiStreamingEstimator(len(bodies), window=0.05, mode=mode, ns=ns, capacity=16, parallel=parallel)  # small: grows
    got = {b: [] for b in range(len(bodies))}
    codes_all = []
    for a in range(0, len(stream), chunk):
        part = stream[a : a + chunk]
        slots, est, codes = multi.push([c[1] for c in part], [c[0] for c in part], [c[2] for c in part], [c[3] for c in part])
        assert chunk < PARALLEL_ROWS or len(est) >= PARALLEL_ROWS
        codes_all += codes.tolist()
        for b in range(len(bodies)):
            got[b].append(est.take(slots == b))
    slots, est, _ = multi.flush()
    for b in range(len(bodies)):
        got[b].append(est.take(slots == b))
    assert {REASONS[c] for c in codes_all} == {"", "non_unit_quaternion", "non_increasing_time"}
    for b, (t, p, q) in enumerate(bodies):
        one = posedot.Estimates.concat(got[b], 0.05, mode)
        ref = posedot.estimate(t, p, q, window=0.05, mode=mode)
        assert np.array_equal(one.t, ref.t) and np.array_equal(one.n, ref.n) and np.array_equal(one.valid, ref.valid)
        for k in FIELDS:
            assert rel_err(getattr(ref, k), getattr(one, k)) <= 1e-9, (b, k)


def test_dropouts_and_added_slots():
    t, p, q = _bodies(k=1, n=200)[0]
    valid = np.ones(200, dtype=bool)
    valid[70] = False
    multi = MultiStreamingEstimator(1, window=0.05, mode="causal")
    multi.add_slots(2)
    slots, est, codes = multi.push(np.full(200, 2), t, p, q, valid)
    assert (slots == 2).all() and len(est) == 199 and (codes == 0).all()
    ref = posedot.estimate(t, p, q, window=0.05, mode="causal", valid=valid)
    assert np.array_equal(est.n, ref.n[valid])
