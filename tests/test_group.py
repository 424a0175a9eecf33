"""Instances of one prefix and input share the bodies behind a router: each state published once, a dead instance's
bodies taken over within a second, a joiner's taken over without a state twice or missing."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
import zenoh

from posedot_service import Service, load_settings

from zenoh_helpers import Collector, config, endpoint, free_port, get, wait_for

MP = zenoh.Encoding("application/msgpack")
BODIES = [f"g{k:02d}" for k in range(20)]
ENV = {"POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block", "POSEDOT_HISTORY__DIR": ""}


class Load:
    """Every body's pose every 20 ms, stamped with the wall clock, from a thread of its own."""

    def __init__(self, session):
        self.session, self.sent = session, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            t = time.time()
            for body in BODIES:
                self.session.put(f"mocap/{body}/pose", msgpack.packb({"t": t, "p": [np.sin(t), 0.0, 0.0], "q": [1.0, 0, 0, 0]}),
                                 encoding=MP, congestion_control=zenoh.CongestionControl.BLOCK)
            self.sent.append(t)
            time.sleep(0.02)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


@pytest.fixture
def net():
    """A router, a client session to it, and in-process instances made on demand (all closed at the end)."""
    rport = free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    client = zenoh.open(config(connect=endpoint(rport), mode="client"))
    made = []

    def instance(name):
        s = load_settings(env={**ENV, "POSEDOT_INSTANCE": name})
        z = zenoh.open(config(connect=endpoint(rport), mode="client", service=True))
        svc = Service(s, z)
        svc.start()
        made.append((svc, z))
        return svc

    yield endpoint(rport), client, instance
    for svc, z in made:
        if svc._running.is_set():
            svc.stop()
        z.close()
    client.close()
    router.close()


def _members(client, n):
    """Every instance's @status once n of them have joined one group."""
    def joined():
        statuses = [m for _, m in get(client, "posedot/@status", timeout=2.0)[0]]
        ok = len(statuses) == n and all(m["group"] and m["group"]["joined"] and len(m["group"]["members"]) == n for m in statuses)
        return statuses if ok else None
    return wait_for(joined, timeout=300, what=f"{n} instances joined")


def _check_once(out, sent, after, gap=None):
    """Each body's states: none twice; every pose sent after `after` there, or (gap) no hole longer than gap seconds."""
    for body in BODIES:
        got = [m["t"] for m in out.messages(body)]
        twice = [t for t, c in Counter(got).items() if c > 1]
        assert not twice, f"{body}: {len(twice)} states published twice: " + repr(
            [(m["t"], m["seq"]) for m in out.messages(body) if m["t"] in twice[:2]])
        want = [t for t in sent if t >= after]
        have = set(got)
        if gap is None:
            missing = [t for t in want if t not in have]
            assert not missing, f"{body}: {len(missing)} of {len(want)} states missing"
        else:
            ts = sorted(t for t in have if t >= after)
            assert ts and max(np.diff([after, *ts, want[-1]])) <= gap, f"{body}: a hole of {max(np.diff([after, *ts, want[-1]])):.2f} s"


def test_two_instances_share_twenty_bodies_and_publish_each_state_once(net):
    _, client, instance = net
    a, b = instance("gA"), instance("gB")
    out = Collector(client, "posedot/*/state")
    statuses = _members(client, 2)
    with Load(client) as load:
        time.sleep(1.0)
        start = load.sent[-1]
        time.sleep(1.5)
    wait_for(lambda: all(len(out.messages(x)) >= 60 for x in BODIES), what="states of every body")
    time.sleep(0.3)
    _check_once(out, load.sent[:-5], start)
    owners = {body: m["bodies"][body]["owner"] for _, m in [(None, s) for s in [x for _, x in get(client, "posedot/@status")[0]]]
              for body in m["bodies"]}
    assert set(owners.values()) == {"gA", "gB"} and set(owners) == set(BODIES)
    ok, err = get(client, "posedot/*/state")  # a wildcard query: each body answered once, by its owner
    assert not err and sorted(k for k, _ in ok) == [f"posedot/{x}/state" for x in BODIES]
    assert statuses and a.group.joined and b.group.joined


def test_the_bodies_of_a_killed_instance_go_on_within_a_second_with_no_state_twice(net, tmp_path):
    ep, client, instance = net
    env = {**os.environ, **ENV, "POSEDOT_INSTANCE": "victim"}
    victim = subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", endpoint(free_port()), "--connect", ep],
                              env=env, stderr=subprocess.DEVNULL)
    try:
        instance("survivor")
        out = Collector(client, "posedot/*/state")
        _members(client, 2)
        with Load(client) as load:
            time.sleep(1.5)
            start = load.sent[-1]
            victim.kill()
            killed = time.time()
            time.sleep(2.0)
        wait_for(lambda: all(m["t"] >= killed + 1.0 for x in BODIES for m in out.messages(x)[-1:]), what="every body after the kill")
        status = [m for _, m in get(client, "posedot/@status")[0]]
        assert len(status) == 1 and status[0]["group"]["members"] == ["survivor"] and status[0]["group"]["takeovers"] > 0
        _check_once(out, load.sent[:-5], start, gap=1.0)
    finally:
        victim.kill()
        victim.wait()


def test_a_third_instance_joins_and_takes_its_bodies_over_with_no_state_twice_or_missing(net):
    _, client, instance = net
    instance("gA")
    instance("gB")
    out = Collector(client, "posedot/*/state")
    _members(client, 2)
    with Load(client) as load:
        time.sleep(0.5)
        start = load.sent[-1]
        c = instance("gC")
        _members(client, 3)
        time.sleep(1.0)
    time.sleep(0.5)
    _check_once(out, load.sent[:-5], start)
    assert c.group.stats["handovers_in"] > 0
    owners = {}
    for _, m in get(client, "posedot/@status")[0]:
        owners.update({body: v["owner"] for body, v in m["bodies"].items()})
    assert set(owners.values()) == {"gA", "gB", "gC"}
    seqs = {x: [m["seq"] for m in out.messages(x)] for x in BODIES}
    moved = [x for x in BODIES if owners[x] == "gC"]
    assert all(np.all(np.diff(seqs[x]) == 1) for x in moved), "the joiner's numbering goes on from the old owner's"
