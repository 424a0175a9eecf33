"""[output] advanced: a consumer cut off by a router restart gets back, from the publisher's cache, the states it missed."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh
import zenoh.ext as ze
from test_service import lab  # noqa: F401 - a fixture

from posedot_service import Service, load_settings, wire

from zenoh_helpers import config, endpoint, free_port, get, wait_for

MP = zenoh.Encoding("application/msgpack")


def test_after_a_router_restart_an_advanced_subscriber_recovers_every_state_it_missed():
    rport, sport = free_port(), free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    settings = load_settings(env={"POSEDOT_INSTANCE": "adv", "POSEDOT_OUTPUT__ADVANCED": "true", "POSEDOT_ESTIMATOR__MODES": '["causal"]',
                                  "POSEDOT_HISTORY__DIR": "", "POSEDOT_OUTPUT__ADVANCED_HEARTBEAT": "0.2"})
    srv = zenoh.open(config(listen=endpoint(sport), connect=endpoint(rport), service=True))
    service = Service(settings, srv)
    service.start()
    feeder = zenoh.open(config(connect=endpoint(sport)))  # straight to the service: input goes on while the router is down
    consumer = zenoh.open(config(connect=endpoint(rport), mode="client", service=True))  # only through the router (a peer would find the service by gossip)
    got, lock = [], threading.Lock()

    def on_state(sample):
        with lock:
            got.append(msgpack.unpackb(sample.payload.to_bytes())["seq"])

    sub = ze.declare_advanced_subscriber(consumer, "posedot/r/state", on_state, history=ze.HistoryConfig(detect_late_publishers=True),
                                         recovery=ze.RecoveryConfig(heartbeat=True), subscriber_detection=True)
    stop = threading.Event()

    def feed():
        while not stop.is_set():
            t = time.time()
            feeder.put("mocap/r/pose", msgpack.packb({"t": t, "p": [np.sin(t), 0.0, 0.0], "q": [1.0, 0, 0, 0]}), encoding=MP)
            time.sleep(0.01)

    loader = threading.Thread(target=feed, daemon=True)
    try:
        wait_for(lambda: get(consumer, "posedot/@status", timeout=2.0)[0], timeout=20, what="the service through the router")
        wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled (a fresh clone's first service test)")
        loader.start()
        wait_for(lambda: len(got) > 50, what="states through the router")
        router.close()  # cut off: the service goes on estimating, into its cache
        time.sleep(1.5)
        seen_while_cut, made_while_cut = len(got), service.status()["bodies"]["r"]["estimated"]
        router = zenoh.open(config(listen=endpoint(rport), mode="router"))
        time.sleep(2.0)
        stop.set()
        loader.join()
        made = service.status()["bodies"]["r"]["estimated"]
        assert made < settings.output.advanced_cache  # the whole run fits in the cache
        wait_for(lambda: len(set(got)) == made, timeout=30, what=f"all {made} states, the missed ones recovered")
        with lock:
            assert sorted(got) == list(range(made))  # each once
        assert made_while_cut - seen_while_cut > 50  # the cut kept states from it, and they came back
    finally:
        stop.set()
        sub.undeclare()
        service.stop()
        for z in (consumer, feeder, srv, router):
            z.close()


def test_a_service_with_advanced_input_gets_back_the_poses_a_router_restart_cut(tmp_path):
    """posedot simulate --advanced through a router that restarts mid-run: every pose it sent is estimated."""
    rport = free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    settings = load_settings(env={"POSEDOT_INSTANCE": "advin", "POSEDOT_INPUT__ADVANCED": "true", "POSEDOT_ESTIMATOR__MODES": '["causal"]',
                                  "POSEDOT_HISTORY__DIR": ""})
    srv = zenoh.open(config(connect=endpoint(rport), mode="client", service=True))
    service = Service(settings, srv)
    service.start()
    wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")
    sim = subprocess.Popen([sys.executable, "-m", "posedot", "simulate", "--bodies", "1", "--rate", "100", "--duration", "5",
                            "--no-truth", "--advanced", "--connect", endpoint(rport)], stderr=subprocess.PIPE, text=True)
    try:
        received = lambda: sum(b["received"] for b in service.status()["bodies"].values())  # noqa: E731
        wait_for(lambda: received() > 50, timeout=30, what="poses through the router")
        router.close()
        time.sleep(1.5)
        during = received()
        router = zenoh.open(config(listen=endpoint(rport), mode="router"))
        assert sim.wait(timeout=60) == 0
        sent = int(sim.stderr.read().split("sent ")[1].split()[0])
        wait_for(lambda: received() == sent, timeout=30, what=f"all {sent} poses, the cut ones recovered")
        status = service.status()
        body = next(iter(status["bodies"].values()))
        assert body["estimated"] == sent and not body["rejected"] and sent - during > 100  # the cut held back many
    finally:
        if sim.poll() is None:
            sim.kill()
        service.stop()
        srv.close()
        router.close()


def test_the_sequence_numbers_a_bridge_sends_count_what_was_lost_on_the_way_in(lab):  # noqa: F811
    """seq on single poses (the compiled and the generic reader), batches and frames: missing numbers counted per body."""
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")

    def pose(body, k, seq, json=False):
        msg = {"t": 1.0 + 0.01 * k, "p": [0.0, 0.0, 0.0], "q": [1.0, 0, 0, 0], "seq": seq}
        if json:
            client.put(f"mocap/{body}/pose", wire.dumps(msg, wire.JSON), encoding=zenoh.Encoding("application/json"))
        else:
            client.put(f"mocap/{body}/pose", msgpack.packb(msg), encoding=MP)

    for k, seq in enumerate([0, 1, 2, 5, 6, 9]):  # 3 and 4, 7 and 8 lost
        pose("single", k, seq)
        pose("viajson", k, seq, json=True)
    client.put("mocap/batch/pose", msgpack.packb({"t": [1.0, 1.01, 1.02], "p": [[0.0] * 3] * 3, "q": [[1.0, 0, 0, 0]] * 3, "seq": [10, 11, 13]}),
               encoding=MP)
    for k, seq in enumerate([100, 101, 104, 3]):  # two lost, then the bridge restarted
        client.put("mocap/frame", msgpack.packb({"t": 1.0 + 0.01 * k, "seq": seq, "bodies": {"f1": {"p": [0.0] * 3, "q": [1.0, 0, 0, 0]},
                                                                                          "f2": {"valid": False}}}), encoding=MP)
    client.put("mocap/bad/pose", msgpack.packb({"t": 1.0, "p": [0.0] * 3, "q": [1.0, 0, 0, 0], "seq": -1}), encoding=MP)
    expected = {"single": (4, 0), "viajson": (4, 0), "batch": (1, 0), "f1": (2, 1), "f2": (2, 1)}

    def counts():
        bodies = service.status()["bodies"]
        return {b: (bodies[b]["input_gaps"], bodies[b]["input_restarts"]) for b in expected if b in bodies}

    wait_for(lambda: counts() == expected, what=f"the gaps counted: {expected}")
    assert service.status()["counters"].get("malformed") == 1  # a negative seq is refused, and makes no body
