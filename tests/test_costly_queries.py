"""Costly queries over a full history, on real sessions: refused or cut to their limit before their work.

Before, a query rendered every reply it matched and only then compared their number with the cap, and
held its thread for the whole of it without a beat: a few `posedot/*/estimate` over a full history (every
body's poses re-estimated, seconds each) made the watchdog find a query thread with work waiting and no
progress, and `posedot serve` exited.
"""

import threading
import time

import msgpack
import numpy as np
import zenoh
from test_service import _poses, lab  # noqa: F401 - lab is a fixture

import posedot

from zenoh_helpers import get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")
BODIES, POSES = 16, 20_000  # 320,000 poses: ~2 s of re-estimating on this machine, twice the stall timeout


def _fill(client, t, p, q) -> None:
    """Every body's poses, in frames (body j at p + j)."""
    pub = client.declare_publisher("mocap/frame", encoding=MP, congestion_control=zenoh.CongestionControl.BLOCK)
    for i in range(len(t)):
        pub.put(msgpack.packb({"t": float(t[i]), "bodies": {f"b{j}": {"p": (p[i] + j).tolist(), "q": q[i].tolist()}
                                                             for j in range(BODIES)}}))
    last = f"posedot/b{BODIES - 1}/state"
    wait_for(lambda: (ok := get(client, last)[0]) and ok[0][1]["t"] == t[-1], timeout=120, what="every pose estimated")


def test_costly_queries_are_refused_or_cut_to_their_limit_before_their_work(lab):  # noqa: F811
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "WATCHDOG__STALL_TIMEOUT": "1.0", "HISTORY__DIR": "",
                           "HISTORY__QUERY_CAP": "5000"})
    settle(client)
    t, p, q = _poses(POSES, rate=1000.0)
    _fill(client, t, p, q)
    selectors = ["posedot/*/estimate", "posedot/*/pose", "posedot/*/estimate?_time=[..]", "posedot/*/estimate?limit=60",
                 "posedot/*/estimate?limit=60;method=smoother", "posedot/*/pose?limit=70", "posedot/*/state?_time=[..];limit=80"]
    answers = {}

    def ask(sel):
        answers[sel] = get(client, sel, timeout=60)

    asking = [threading.Thread(target=ask, args=(sel,)) for sel in selectors]
    for th in asking:  # all at once: more than the query threads
        th.start()
    while any(th.is_alive() for th in asking):
        assert service.health == "ok"  # no query thread held past the watchdog's 1 s
        time.sleep(0.05)
    for sel in selectors[:3]:
        ok, err = answers[sel]
        assert not ok and f"matches {BODIES * POSES} replies, over the server's cap of 5000" in err[0], sel
    assert [len(answers[sel][0]) for sel in selectors[3:]] == [60, 60, 70, 80]
    assert service.health == "ok"
    # cut to their limit, the answers are what the whole history gives: the first body's first poses
    for sel, how in ((selectors[3], {}), (selectors[4], {"method": "smoother"})):
        ref = posedot.estimate(t, p, q, mode="causal", **how)
        got = answers[sel][0]
        assert {key for key, _ in got} == {"posedot/b0/estimate"}
        assert [m["t"] for _, m in got] == t[:60].tolist()
        for k in ("v", "omega", "a", "alpha", "sigma_v"):
            want = getattr(ref, k)[:60]
            np.testing.assert_allclose([m[k] for _, m in got], want, rtol=0, atol=1e-9 * np.nanmax(np.abs(want)), err_msg=(sel, k))
    assert [m["t"] for _, m in answers[selectors[5]][0]] == t[:70].tolist()
    assert [m["t"] for _, m in answers[selectors[6]][0]] == t[:80].tolist()
