"""posedot.client against live services: one instance on a peer link, and two sharing the bodies behind a router."""

from __future__ import annotations

import asyncio
import math
from collections import Counter

import msgpack
import numpy as np
import pytest
import zenoh

import posedot
from posedot.client import AsyncClient, Client, QueryRefused, QueryTooLarge, ServiceUnavailable, State, UnknownBody
from posedot.client.records import VECTORS
from posedot_service import Service, load_settings

from zenoh_helpers import Collector, config, endpoint, free_port, get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")
RATE, N = 200.0, 300
CAP = 200


def trajectory(t0: float, n: int = N, phase: float = 0.0):
    """A helix with a turning attitude: t (s), p (n, 3), q (n, 4)."""
    t = t0 + np.arange(n) / RATE
    s = t - t0
    p = np.stack([np.cos(2 * s + phase), np.sin(3 * s), 0.5 * s**2], axis=1)
    ang = 1.3 * s + 0.4 * s**2
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    q = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], axis=1)
    noise = np.random.default_rng(int(t0)).normal(0.0, 1e-4, (n, 7))  # 0.1 mm, ~0.01°: a mocap's noise, so that σ is not round-off
    q = q + noise[:, 3:]
    return t, p + noise[:, :3], q / np.linalg.norm(q, axis=1)[:, None]


def send(session, body: str, t, p, q, ns: bool = False) -> None:
    msg = {"t_ns" if ns else "t": (np.round(t * 1e9).astype(np.int64) if ns else t).tolist(), "p": p.tolist(), "q": q.tolist()}
    session.put(f"mocap/{body}/pose", msgpack.packb(msg), encoding=MP, congestion_control=zenoh.CongestionControl.BLOCK)


def assert_same(history, messages) -> None:
    """A History row for row against state messages: every field equal, to the bit (NaN equal to NaN)."""
    assert len(history) == len(messages) and messages
    tkey = "t_ns" if "t_ns" in messages[0] else "t"
    assert history.t.tolist() == [m[tkey] for m in messages]
    for name in VECTORS:
        np.testing.assert_array_equal(getattr(history, name), np.array([m[name] for m in messages], dtype=float), err_msg=name)
    assert history.n.tolist() == [m["n"] for m in messages] and history.valid.tolist() == [m["valid"] for m in messages]
    assert history.seq.tolist() == [m["seq"] for m in messages]
    assert {history.mode} == {m["mode"] for m in messages} and all(m["window"] == history.window for m in messages)
    if "imu" in messages[0]:
        np.testing.assert_array_equal(history.imu_accel, [m["imu"]["accel"] for m in messages])
        np.testing.assert_array_equal(history.imu_gyro, [m["imu"]["gyro"] for m in messages])


@pytest.fixture(scope="module")
def one():
    """One service (centred and causal, a virtual IMU on arm, a query cap of CAP), arm's and ns1's poses sent once."""
    port = free_port()
    env = {"POSEDOT_INSTANCE": f"client{port}", "POSEDOT_ESTIMATOR__MODES": '["centered", "causal"]', "POSEDOT_HISTORY__DIR": "",
           "POSEDOT_HISTORY__QUERY_CAP": str(CAP), "POSEDOT_IMU__arm__LEVER_ARM": "[0, 0, 0.01]",
           "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    server = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), server)
    service.start()
    wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")  # a cold numba cache takes minutes
    raw = zenoh.open(config(connect=endpoint(port)))
    out = Collector(raw, "posedot/*/state")
    client = Client(connect=endpoint(port))
    got: list[State] = []
    sub = client.subscribe("*", got.append)
    settle(raw)
    settle(client.session)
    poses = {"arm": trajectory(1000.0), "ns1": trajectory(2000.0, phase=0.5)}
    send(raw, "arm", *poses["arm"])
    send(raw, "ns1", *poses["ns1"], ns=True)
    for body in poses:  # every causal estimate, and every centred one but the last window's (pending)
        wait_for(lambda b=body: len(out.messages(b, "causal")) == N and len(out.messages(b, "centered")) >= N - 12, timeout=120,
                 what=f"{body}'s estimates")
    yield {"service": service, "raw": raw, "out": out, "client": client, "got": got, "sub": sub, "poses": poses, "ep": endpoint(port)}
    sub.close()
    client.close()
    service.stop()
    raw.close()
    server.close()


def by_time(messages):
    return sorted(messages, key=lambda m: m.get("t_ns", m.get("t")))


def test_history_equals_the_published_states_field_by_field(one):
    c, out = one["client"], one["out"]
    for body in ("arm", "ns1"):
        for mode in ("centered", "causal"):
            h = c.history(body, limit=CAP, mode=mode)
            want = by_time(out.messages(body, mode))[:CAP]
            assert_same(h, want)
            assert isinstance(h, posedot.Estimates) and h.body == body and h.method == "window" and h.window == 0.1
    h = c.history("ns1", mode="causal", limit=5)
    assert h.t.dtype == np.int64  # a t_ns stream keeps its integer nanoseconds
    # a range: the bounds in seconds of the stream's own time base
    t = one["poses"]["arm"][0]
    h = c.history("arm", start=t[100], end=t[149], mode="causal")
    assert h.t.tolist() == t[100:150].tolist()
    ok, err = get(one["raw"], f"posedot/arm/state?_time=[{float(t[100])!r}..{float(t[149])!r}];mode=causal")  # as raw zenoh gives it
    assert not err
    assert_same(h, by_time([m for _, m in ok]))


def test_latest_is_the_newest_state(one):
    c, out = one["client"], one["out"]
    for mode in ("centered", "causal"):
        s = c.latest("arm", mode=mode)
        newest = by_time(out.messages("arm", mode))[-1]
        assert s.t == newest["t"] and s.seq == newest["seq"] and s.mode == mode and s.message == newest
        np.testing.assert_array_equal(s.omega, newest["omega"])
        assert s.imu is not None and s.imu.gyro.tolist() == newest["imu"]["gyro"]
    assert c.latest("arm").mode == "centered"  # the service's first mode
    s = c.latest("ns1", mode="causal")
    assert isinstance(s.t, int) and s.seconds == pytest.approx(s.t * 1e-9, rel=1e-15)


def test_reestimate_and_poses_equal_the_library_on_the_same_poses(one):
    c = one["client"]
    t, p, q = one["poses"]["arm"]
    halves = [c.poses("arm", t[0], t[149]), c.poses("arm", t[150], t[-1])]  # the cap is 200
    kept_t, kept_p, kept_q = (np.concatenate([getattr(h, f) for h in halves]) for f in ("t", "p", "q"))
    assert kept_t.tolist() == t.tolist() and all(h.valid.all() for h in halves)
    np.testing.assert_array_equal(kept_p, p)
    np.testing.assert_allclose(kept_q, q / np.linalg.norm(q, axis=1)[:, None], rtol=0, atol=1e-15)
    lo, hi = t[40], t[199]
    for kwargs, local in (({"window": 0.05}, {"window": 0.05}), ({"method": "smoother"}, {"method": "smoother"})):
        for mode in ("centered", "causal"):
            got = c.estimate("arm", lo, hi, mode=mode, **kwargs)
            ref = posedot.estimate(t, kept_p, kept_q, mode=mode, **local).take(slice(40, 200))  # the poses as the service holds them
            assert got.t.tolist() == ref.t.tolist() and got.valid.tolist() == ref.valid.tolist() and got.method == local.get("method", "window")
            for name in ("v", "omega", "a", "alpha"):
                want, have = getattr(ref, name)[ref.valid], getattr(got, name)[got.valid]
                np.testing.assert_allclose(have, want, rtol=0, atol=1e-9 * np.abs(want).max(), err_msg=f"{kwargs} {mode} {name}")
            for name in ("sigma_v", "sigma_alpha"):  # from residual sums of squares: to ~1e-16 of Σy² over the residuals', here ~1e-8
                np.testing.assert_allclose(getattr(got, name)[got.valid], getattr(ref, name)[ref.valid], rtol=1e-6, err_msg=f"{kwargs} {mode} {name}")


def test_errors_are_typed_and_carry_the_services_words(one):
    c = one["client"]
    with pytest.raises(UnknownBody) as e:
        c.latest("nobody")
    assert e.value.body == "nobody" and e.value.known == ["arm", "ns1"]
    with pytest.raises(UnknownBody):
        c.history("nobody", 0.0, 1e9)
    with pytest.raises(QueryTooLarge) as e:  # N states of arm per mode, over the cap without a limit
        c.history("arm", mode="causal")
    assert "over the server's cap of 200" in str(e.value) and e.value.texts
    with pytest.raises(QueryTooLarge, match="over the server's cap"):
        c.history("arm", limit=CAP + 1)
    with pytest.raises(QueryTooLarge, match="max_reestimate_window"):
        c.estimate("arm", window=60.0)
    with pytest.raises(QueryRefused, match="expected centered or causal") as e:
        c.latest("arm", mode="sideways")
    assert type(e.value) is QueryRefused
    with pytest.raises(QueryRefused, match="window= is a setting of method=window"):
        c.estimate("arm", window=0.05, method="smoother")
    with pytest.raises(ValueError, match="one body's name"):
        c.history("*")
    assert c.history("arm", start=0.0, end=1.0).t.size == 0  # a known body, a range before its poses: truly empty
    nobody = Client(connect=endpoint(free_port()), timeout=1.0)
    try:
        with pytest.raises(ServiceUnavailable, match="no posedot service"):
            nobody.latest("arm")
        with pytest.raises(ServiceUnavailable, match="within 0.5 s"):
            nobody.wait_for_service(0.5)
    finally:
        nobody.close()


def test_subscribe_delivers_each_state_once(one):
    got, out = one["got"], one["out"]
    wait_for(lambda: len(got) == len(out.messages()), timeout=30, what="every state at the client's subscriber")
    keys = Counter((s.body, s.mode, s.seq) for s in got)
    assert max(keys.values()) == 1 and set(keys) == {(m["body"], m["mode"], m["seq"]) for m in out.messages()}
    assert one["sub"].undecodable == 0 and one["sub"].callback_errors == 0


def test_stream_and_the_async_client(one):
    c, raw, ep = one["client"], one["raw"], one["ep"]
    t, p, q = trajectory(3000.0, n=40)
    with c.stream("late") as live:
        settle(c.session)
        send(raw, "late", t, p, q)
        first = [live.get(timeout=30) for _ in range(40)]  # causal ones at once; centred ones but the last window's
    assert all(s is not None and s.body == "late" for s in first) and live.dropped == 0

    async def main():
        async with AsyncClient(connect=ep) as ac:
            s = await ac.latest("arm", mode="causal")
            h = await ac.history("arm", mode="causal", limit=10)
            stream = ac.stream("late2")
            await asyncio.sleep(0.3)
            send(raw, "late2", *trajectory(4000.0, n=20))
            states = [await stream.get(timeout=30) for _ in range(20)]
            stream.close()
            rest = await asyncio.wait_for(_drain(stream), 5)  # what was buffered, then the end
            assert all(x.body == "late2" for x in rest)
            silent = ac.stream("silent")
            waiting = asyncio.ensure_future(_drain(silent))
            await asyncio.sleep(0.1)
            silent.close()  # a reader waiting for the next state gets the end of the stream
            assert await asyncio.wait_for(waiting, 5) == []
            with pytest.raises(UnknownBody):
                await ac.latest("nobody")
            return s, h, states

    s, h, states = asyncio.run(main())
    assert s.t == c.latest("arm", mode="causal").t and len(h) == 10
    assert all(x is not None and x.body == "late2" for x in states)


async def _drain(stream) -> list:
    return [s async for s in stream]


def test_two_instances_behind_a_router_answer_as_one():
    """A group of two: history gathered from both owners equals what was published, each state once, through a router."""
    rport = free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    made, bodies = [], [f"r{k}" for k in range(6)]
    try:
        for name in ("cA", "cB"):
            z = zenoh.open(config(connect=endpoint(rport), mode="client", service=True))
            env = {"POSEDOT_INSTANCE": name, "POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_HISTORY__DIR": "",
                   "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
            made.append((Service(load_settings(env=env), z), z))
            made[-1][0].start()
            wait_for(lambda: made[-1][0].health == "ok", timeout=300, what="the kernels compiled")
        c = Client(connect=endpoint(rport), timeout=5.0)
        made.append((None, c))
        joined = lambda: (s := c.status()) and len(s) == 2 and all(x["group"] and x["group"]["joined"] and len(x["group"]["members"]) == 2
                                                                   for x in s)  # noqa: E731
        wait_for(joined, timeout=300, what="both instances joined")
        got: list[State] = []
        with pytest.raises(ValueError, match="drone"):  # zenoh's wildcard is $* inside a chunk
            c.subscribe("r*", got.append)
        with c.subscribe("r$*", got.append):
            settle(c.session)
            for k, body in enumerate(bodies):
                send(c.session, body, *trajectory(100.0 * (k + 1), n=120))
            wait_for(lambda: len(got) == 120 * len(bodies), timeout=60, what="every state once")
            owners = {b: x["bodies"][b]["owner"] for x in c.status() for b in x["bodies"]}
            assert set(owners.values()) == {"cA", "cB"}
            for body in bodies:
                mine = sorted((s for s in got if s.body == body), key=lambda s: s.seconds)
                assert [s.seq for s in mine] == list(range(120))
                assert_same(c.history(body), [s.message for s in mine])
                assert c.latest(body).t == mine[-1].t
            assert not math.isnan(got[-1].window)
    finally:
        for svc, z in reversed(made):
            if svc is not None and svc._running.is_set():
                svc.stop()
            z.close()
        router.close()


def test_garbage_on_a_state_key_is_counted_not_delivered(one):
    c = one["client"]
    z = c.session  # its own puts reach its own subscribers: peers do not route between each other
    got: list = []
    with c.subscribe("junk", got.append) as sub, c.subscribe("junk", lambda s: 1 / 0) as failing:
        z.put("posedot/junk/state", b"\xc1", encoding=MP)  # not msgpack
        z.put("posedot/junk/state", msgpack.packb({"body": "junk", "t": 1.0}), encoding=MP)  # no fields
        good = dict(one["out"].messages("arm")[0], body="junk")
        z.put("posedot/junk/state", msgpack.packb(good), encoding=MP)
        wait_for(lambda: sub.undecodable == 2 and len(got) == 1 and failing.callback_errors == 1, what="two refused, one delivered")
    assert got[0].body == "junk" and got[0].t == good["t"] and failing.received == 1


def test_posedot_query_without_a_range_gives_the_latest_state(one):
    import csv
    import io
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "posedot", "query", "arm", "--mode", "causal", "--connect", one["ep"]],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    header, *rows = list(csv.reader(io.StringIO(proc.stdout)))
    assert len(rows) == 1 and float(rows[0][header.index("t")]) == one["client"].latest("arm", mode="causal").t
