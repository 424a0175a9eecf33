"""Which kind a query asks for, and its parameters, on real sessions: never answered as something else."""

import msgpack
import numpy as np
import pytest
import zenoh
from test_service import _poses, lab  # noqa: F401 - lab is a fixture

import posedot

from zenoh_helpers import get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")


@pytest.fixture
def body(lab):  # noqa: F811
    """A service (causal, window 0.05 s) that has estimated 200 poses of body b."""
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "ESTIMATOR__WINDOW": "0.05", "HISTORY__DIR": ""})
    settle(client)
    t, p, q = _poses(200)
    for i in range(len(t)):
        client.put("mocap/b/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
    wait_for(lambda: (ok := get(client, "posedot/b/state")[0]) and ok[0][1]["t"] == t[-1], what="every pose estimated")
    return client, t, p, q


def test_a_wildcard_over_the_kinds_gets_each_under_its_own_key(body):
    """posedot/** reached the three queryables, and each answered as the query's last chunk said ("**": a re-estimate),
    under that chunk as a key: 600 re-estimates keyed posedot/b/**."""
    client, t, p, q = body
    ref = posedot.estimate(t, p, q, window=0.05, mode="causal")
    mid = f"[{float(t[50])!r}..{float(t[59])!r}]"
    for sel, states in (("posedot/**?_time=" + mid, 10), ("posedot/b/*?_time=" + mid, 10), ("posedot/*/*", 1)):
        ok, err = get(client, sel)
        assert not err, sel
        by_key = {}
        for key, msg in ok:
            by_key.setdefault(key, []).append(msg)
        assert sorted(by_key) == ["posedot/b/estimate", "posedot/b/pose", "posedot/b/state"], sel
        assert len(by_key["posedot/b/state"]) == states
        if states == 1:
            assert by_key["posedot/b/state"][0]["t"] == t[-1]
            continue
        for key in ("posedot/b/estimate", "posedot/b/pose", "posedot/b/state"):
            assert [m["t"] for m in by_key[key]] == t[50:60].tolist(), (sel, key)
        assert all("v" not in m for m in by_key["posedot/b/pose"])
        for key in ("posedot/b/estimate", "posedot/b/state"):
            np.testing.assert_allclose([m["v"] for m in by_key[key]], ref.v[50:60], rtol=0, atol=1e-9)


@pytest.mark.parametrize("sel, says", [
    ("posedot/b/state?t=5", "state takes no parameter 't' (it takes _time, limit, mode)"),
    ("posedot/b/state?windw=0.05", "state takes no parameter 'windw'"),
    ("posedot/b/estimate?window_samples=11", "estimate takes no parameter 'window_samples' (it takes _time, t, limit, mode, window, method)"),
    ("posedot/b/pose?mode=causal", "pose takes no parameter 'mode'"),
    ("posedot/b/estimate?_time=[..];_time=[1..2]", "_time is given twice"),
    ("posedot/b/state?limit=3;limit=4", "limit is given twice"),
    ("posedot/@status?sinc=now()", "@status takes no parameter 'sinc' (it takes since)"),
    ("posedot/b/state?mode=centered", "mode=centered: this service estimates causal only ([estimator] modes)"),
    ("posedot/b/state?_time=[nan..]", "'nan' is not a time"),
    ("posedot/b/estimate?t=nan", "'nan' is not a time"),
])
def test_a_parameter_the_path_does_not_take_is_refused_by_name(body, sel, says):
    """Before, it was ignored: state?t=5 answered the latest state, estimate?window_samples=11 the service's window; a
    mode the service does not run, or a NaN time, answered nothing."""
    client = body[0]
    ok, err = get(client, sel)
    assert not ok and len(err) == 1 and says in err[0], err


def test_zenohs_reserved_parameters_pass(body):
    """Names that do not start with a letter or digit are zenoh's own (its selector rules reserve them)."""
    client, t = body[0], body[1]
    ok, err = get(client, "posedot/b/state?_anyke")
    assert not err and [m["t"] for _, m in ok] == [t[-1]]
