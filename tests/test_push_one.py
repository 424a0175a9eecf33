"""StreamingEstimator.push's one-pose path: the same results as push_many and batch, rejections as before,
results that later pushes leave alone, and RowEstimates behaving as Estimates."""

import copy
import dataclasses
import pickle

import numpy as np
import pytest

import posedot
from posedot.batch import Estimates
from posedot.rowview import RowEstimates
from posedot.synthetic import jittered_times, truth

from helpers import FIELDS, noisy, rel_err

ALL = ("t", "p", "q", "n", "valid") + FIELDS + ("sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")
METHODS = [dict(window=0.03), dict(window_samples=9), dict(method="smoother")]
BAD = [  # pose i of the stream, spoilt: (what, reason)
    ("repeat", "non_increasing_time"),
    ("nan_p", "nonfinite_position"),
    ("half_q", "non_unit_quaternion"),
    ("string_t", "time_type"),
    ("short_p", "shape"),
    ("other_type", "time_type"),
]


def _stream(ns: bool, seed: int = 3):
    """Jittered poses with sign flips, a long gap and one just over max_gap (0.1 s)."""
    t = jittered_times(900, 400.0, seed=seed)
    t[400:] += 0.5
    t[650:] += 0.11
    tr = truth(t)
    p, q = noisy(tr, 5e-4, 0.1, seed=seed, flip=0.3)
    keys = np.round(t * 1e9).astype(np.int64) + 1_700_000_000 * 10**9 if ns else t + 1000.0
    return keys, p, q


def _spoil(what, key, p, q, ns):
    """A malformed or refused pose: (key, p, q) spoilt by what ("repeat": key is the previous pose's)."""
    t = key.item()
    if what == "repeat":
        return t, p, q
    if what == "nan_p":
        return t, [p[0], float("nan"), p[2]], q
    if what == "half_q":
        return t, p, q * 0.5
    if what == "string_t":
        return "12:00", p, q
    if what == "short_p":
        return t, p[:2], q
    return (float(t) if ns else int(t * 1e9)), p, q  # the other time type


def _events(keys, p, q, ns):
    """The pushes of one run: ("pose", t, p, q) (good or bad), and ("gap",) once."""
    out, bad = [], 0
    for i in range(len(keys)):
        if i % 97 == 50:
            what, _ = BAD[bad % len(BAD)]
            bad += 1
            j = i - 1 if what == "repeat" else i  # a repeat of the previous pose's time
            t, bp, bq = _spoil(what, keys[j], p[i], q[i], ns)
            out.append(("pose", t, bp, bq))
        if i == 555:
            out.append(("gap",))
        out.append(("pose", keys[i].item(), p[i], q[i]))
    return out


def _run(events, kw, mode, chunk):
    """Estimates and rejections of the events, pose by pose (chunk None) or by push_many of chunks."""
    s = posedot.StreamingEstimator(mode=mode, **kw)
    parts, rejected, accepted, batch = [], [], [], []

    def flush_batch():
        if batch:
            up = s.push_many(*map(list, zip(*batch)))
            parts.append(up.estimates)
            rejected.extend(up.rejected)
            accepted.extend(up.accepted.tolist())
            batch.clear()

    for ev in events:
        if ev[0] == "gap":
            flush_batch()
            parts.append(s.gap())
        elif chunk is None:
            up = s.push(*ev[1:])
            parts.append(up.estimates)
            rejected.extend(up.rejected)
            accepted.extend(up.accepted.tolist())
        else:
            batch.append(ev[1:])
            if len(batch) == chunk:
                flush_batch()
    flush_batch()
    parts.append(s.flush())
    return Estimates.concat(parts, s.window, s.mode, s.window_samples, s.method), rejected, accepted


def _same(a, b):
    for name in ALL:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


@pytest.mark.parametrize("kw", METHODS, ids=["window", "samples", "smoother"])
@pytest.mark.parametrize("mode", ["centered", "causal"])
@pytest.mark.parametrize("ns", [False, True], ids=["s", "ns"])
def test_push_equals_push_many_and_batch(kw, mode, ns):
    keys, p, q = _stream(ns)
    events = _events(keys, p, q, ns)
    one, rej_one, acc_one = _run(events, kw, mode, None)
    many, rej_many, acc_many = _run(events, kw, mode, 37)
    _same(one, many)  # the same kernels: equal to the bit
    assert [(r.index, r.t, r.reason, r.message) for r in rej_one] == [(r.index, r.t, r.reason, r.message) for r in rej_many]
    assert acc_one == acc_many and acc_one.count(False) == len(rej_one)
    assert sorted({r.reason for r in rej_one}) == sorted({reason for _, reason in BAD})
    # the rejected poses change nothing: batch over the good ones, the gap as a dropout
    valid = np.ones(len(keys) + 1, bool)
    valid[555] = False
    t_all = np.insert(keys, 555, keys[555] - (1 if ns else 1e-6))
    p_all, q_all = np.insert(p, 555, 0.0, axis=0), np.insert(q, 555, [1.0, 0, 0, 0], axis=0)
    ref = posedot.estimate(t_all, p_all, q_all, mode=mode, valid=valid, **kw)
    ref = ref.take(valid)
    assert np.array_equal(one.t, ref.t) and np.array_equal(one.valid, ref.valid) and np.array_equal(one.n, ref.n)
    for name in FIELDS:
        assert rel_err(getattr(ref, name), getattr(one, name)) <= 1e-9, name


@pytest.mark.parametrize("kw", METHODS, ids=["window", "samples", "smoother"])
def test_a_returned_update_is_not_changed_by_later_pushes(kw):
    keys, p, q = _stream(False, seed=4)
    s = posedot.StreamingEstimator(**kw)
    ups = [s.push(keys[i].item(), p[i], q[i]) for i in range(len(keys))]
    many = _run([("pose", keys[i].item(), p[i], q[i]) for i in range(len(keys))], kw, "centered", 50)[0]
    got = Estimates.concat([u.estimates for u in ups] + [s.flush()], s.window, s.mode, s.window_samples, s.method)
    _same(got, many)  # every field read only now, after all the pushes
    assert all(u.accepted.tolist() == [True] and u.rejected == [] for u in ups)
    with pytest.raises(ValueError):
        ups[-1].accepted[0] = False  # shared, so read-only


def test_the_buffers_grow_with_a_long_window_and_a_gap_emits_many_at_once():
    t = jittered_times(3000, 1000.0, seed=6)
    t[2500:] += 1.0  # closes ~250 pending estimates of the 0.5 s window in one push
    tr = truth(t)
    for kw in (dict(window=1.0), dict(method="smoother", lag=0.4)):
        events = [("pose", float(t[i]), tr["p"][i], tr["q"][i]) for i in range(len(t))]
        one, _, _ = _run(events, kw, "centered", None)
        many, _, _ = _run(events, kw, "centered", 500)
        _same(one, many)
        s = posedot.StreamingEstimator(**kw)
        sizes = [len(s.push(*ev[1:]).estimates) for ev in events]
        assert max(sizes) > 200 and len(one) == len(t)


def test_xyzw_order_lists_and_numpy_scalars_take_the_same_path_results():
    keys, p, q = _stream(False, seed=7)
    xyzw = q[:, [1, 2, 3, 0]]
    a = [("pose", keys[i].item(), p[i], q[i]) for i in range(300)]
    b = [("pose", np.float64(keys[i]), p[i].tolist(), tuple(xyzw[i].tolist())) for i in range(300)]
    one, _, _ = _run(a, {}, "causal", None)
    other, _, _ = _run(b, {"quat_order": "xyzw"}, "causal", None)
    _same(one, other)


def test_row_estimates_behave_as_estimates():
    keys, p, q = _stream(True, seed=8)
    s = posedot.StreamingEstimator(mode="causal", window=0.05)
    ups = [s.push(keys[i].item(), p[i], q[i]) for i in range(200)]
    est = ups[-1].estimates
    assert isinstance(est, RowEstimates) and isinstance(est, Estimates) and len(est) == 1
    assert est.t.dtype == np.int64 and est.t[0] == keys[199] and est.n.dtype == np.int64 and est.valid.dtype == bool
    assert est.window == 0.05 and est.mode == "causal" and est.window_samples == 0 and est.method == "window"
    whole = Estimates.concat([u.estimates for u in ups], 0.05, "causal")
    assert type(whole) is Estimates and len(whole) == 200
    _same(whole.take(slice(199, 200)), est)
    assert type(est.take([0])) is Estimates and type(dataclasses.replace(est, mode="x")) is Estimates
    _same(pickle.loads(pickle.dumps(est)), est)
    est.v[0, 0] = 7.0  # fields are arrays like any Estimates': writable, and assignable
    est.omega = np.zeros((1, 3))
    assert est.v[0, 0] == 7.0 and not est.omega.any() and "RowEstimates(t=" in repr(est)


def test_a_copied_estimator_goes_on_alone():
    keys, p, q = _stream(False, seed=9)
    for kw in METHODS:
        a = posedot.StreamingEstimator(**kw)
        for i in range(300):
            a.push(keys[i].item(), p[i], q[i])
        b = copy.deepcopy(a)
        rest = [("pose", keys[i].item(), p[i], q[i]) for i in range(300, 600)]
        out_a = [a.push(*ev[1:]).estimates for ev in rest] + [a.flush()]
        out_b = [b.push_many(*map(list, zip(*[ev[1:] for ev in rest]))).estimates, b.flush()]
        _same(Estimates.concat(out_a, a.window, a.mode, a.window_samples, a.method),
              Estimates.concat(out_b, b.window, b.mode, b.window_samples, b.method))
