"""The service under hostile input, key floods, slow subscribers, costly queries and dying threads, on real sessions."""

import json
import os
import subprocess
import sys
import threading
import time

import msgpack
import zenoh
from test_service import _check_against_batch, _poses, lab  # noqa: F401 - lab is a fixture

from posedot_service.disk import DiskHistory

from zenoh_helpers import Collector, config, endpoint, free_port, get, settle, wait_for

HERE = os.path.dirname(os.path.abspath(__file__))
MP = zenoh.Encoding("application/msgpack")
JS = zenoh.Encoding.APPLICATION_JSON
GOOD = {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0]}
# Everything a refused sample can be counted as: once, on its body if it has one, else here.
SERVICE_COUNTS = ("invalid_body_name", "malformed", "new_body_refused", "internal_error", "oversized", "dropped_queue",
                  "rejected_body_samples", "ignored_body_samples", "lost_in_failed_cycles")


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def counted(status: dict) -> int:
    return sum(status["counters"].get(k, 0) for k in SERVICE_COUNTS) + sum(sum(b["rejected"].values()) for b in status["bodies"].values())


def hostile(k: int, t_valid: float):
    """The k-th hostile sample: (key, payload, encoding), each refused exactly once."""
    kind = k % 10
    if kind == 0:
        name = ["", "$*", "x?y", "a//b", "*", "**", "a#b", "z" * 300][k // 10 % 8]
        return "mocap/frame", msgpack.packb({"t": 1.0 + k, "bodies": {name: GOOD}}), MP
    if kind == 1:
        return "mocap/**/pose", msgpack.packb({"t": 1.0, **GOOD}), MP
    if kind == 2:
        return f"mocap/fz{k % 97}/pose", b'{"t_ns": 1' + b"0" * 30 + b', "p": [0, 0, 0], "q": [1, 0, 0, 0]}', JS
    if kind == 3:
        return f"mocap/fz{k % 89}/pose", b'{"t": 1' + b"0" * 400 + b', "p": [0, 0, 0], "q": [1, 0, 0, 0]}', JS
    if kind == 4:
        return f"mocap/fz{k % 83}/pose", b'{"t": 1e400, "p": [0, 0, 0], "q": [1, 0, 0, 0]}', JS
    if kind == 5:
        return f"mocap/fz{k % 79}/pose", msgpack.packb({"t_ns": -(2**63), **GOOD}), MP
    if kind == 6:
        return f"mocap/fz{k % 73}/pose", bytes((k * 7 + i) % 256 for i in range(24)), MP
    if kind == 7:  # on the valid body's own key: counted on it
        return "mocap/valid/pose", msgpack.packb({"t": t_valid, "p": [0, 0], "q": [1, 0, 0, 0]}), MP
    if kind == 8:
        return f"mocap/fz{k % 71}/pose", (b"[" * 3000 + b"]" * 3000) if k % 1000 == 8 else b'{"p": [0, 0, 0]}', JS
    return "mocap/frame", msgpack.packb({"t": "noon", "bodies": {"f": GOOD}}), MP


def test_fuzz_hostile_payloads_beside_a_valid_body(lab):  # noqa: F811
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "QUEUE__POLICY": "block"})
    settle(client)
    rss0 = rss_mb()
    t, p, q = _poses(n=2000)
    n_bad, sent_bad = 100_000, 0
    block = zenoh.CongestionControl.BLOCK  # the flood must not be dropped at its source (put's default drops)
    pub = client.declare_publisher("mocap/valid/pose", encoding=MP, congestion_control=block)
    big = b"\x00" * ((1 << 20) + 1)
    for i in range(len(t)):
        pub.put(msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}))
        for k in range(i * n_bad // len(t), (i + 1) * n_bad // len(t)):
            key, payload, enc = hostile(k, float(t[i]))
            client.put(key, payload, encoding=enc, congestion_control=block)
            sent_bad += 1
        if i % 100 == 50:
            client.put("mocap/valid/pose", big, encoding=MP, congestion_control=block)  # over max_payload: refused unread
            sent_bad += 1
    wait_for(lambda: service.status()["bodies"].get("valid", {}).get("estimated") == len(t), timeout=120, what="every valid estimate")
    wait_for(lambda: counted(service.status()) == sent_bad, timeout=60, what=f"{sent_bad} hostile samples counted")
    # the history holds every estimate (live states may be dropped on a congested link, by design)
    ok, err = get(client, "posedot/valid/state?_time=[..]")
    assert not err
    states = [m for _, m in ok]
    status = service.status()
    assert status["health"] == "ok" and all(th.is_alive() for th in service._threads)
    assert set(status["bodies"]) == {"valid"}  # no hostile sample made a body
    assert status["counters"]["oversized"] == 20 and status["counters"]["invalid_body_name"] == 20_000
    _check_against_batch(states, t, p, q, 0.1, "causal")
    growth = rss_mb() - rss0
    assert growth < 300, f"RSS grew {growth:.0f} MB"  # measured ~60-120 MB (zenoh's buffers, the history)


def test_a_flood_of_distinct_keys_bounds_bodies_log_and_memory(lab):  # noqa: F811
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "QUEUE__POLICY": "block"})
    settle(client)
    rss0, t0 = rss_mb(), time.monotonic()
    for k in range(100_000):
        client.put(f"mocap/key{k}/pose", msgpack.packb({"t": 1.0, **GOOD}), encoding=MP, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: service.status()["counters"].get("rejected_body_samples", 0) == 100_000 - 64, timeout=120, what="every key counted")
    elapsed = time.monotonic() - t0
    status = service.status()
    assert len(status["bodies"]) == 64 and status["health"] == "ok"
    rate = service.settings.watchdog.log_lines_per_s
    assert service._log.written <= rate * (elapsed + 1) + 64, service._log.written  # + the 64 "new body" lines are INFO
    assert rss_mb() - rss0 < 300


BODIES = ("norm", *(f"other{k}" for k in range(29)))


def quiet_for(seconds: float, got: list) -> bool:
    """Whether got stayed the same length for this long."""
    n = len(got)
    time.sleep(seconds)
    return len(got) == n


def test_a_slow_subscriber_stalls_nothing(lab):  # noqa: F811
    """A subscriber taking 20 ms a sample on posedot/**, and re-estimates of huge windows, beside a normal subscriber.

    Each runs in a process of its own (tests/slow_peer.py), as they would in a lab: in one process their
    blocked callbacks would hold zenoh's receiving threads, which every session of a process shares.
    """
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "HISTORY__MAX_REESTIMATE_WINDOW": "5", "OUTPUT__CONGESTION_CONTROL": "drop"})
    normal_session, query_session = (zenoh.open(config(connect=service.test_endpoint)) for _ in range(2))
    peers = {role: subprocess.Popen([sys.executable, os.path.join(HERE, "slow_peer.py"), service.test_endpoint, role],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for role in ("slow", "queries")}
    slow_got, replies = [], []  # (key, seq, t) of each state the slow subscriber took; (states, error) of each costly query
    ready = {role: threading.Event() for role in peers}

    def read_peer(role):
        for line in peers[role].stdout:
            got = json.loads(line)
            if got == "ready":
                ready[role].set()
            elif got[0] == "reply":
                replies.append((got[1], got[2]))
            else:
                slow_got.append(tuple(got))

    def tell_peer(role: str, command: str) -> None:
        peers[role].stdin.write(command + "\n")
        peers[role].stdin.flush()

    for role in peers:
        threading.Thread(target=read_peer, args=(role,), daemon=True).start()
    normal = Collector(normal_session, "posedot/norm/state")
    try:
        settle(normal_session)
        assert all(r.wait(30) for r in ready.values()), "a peer did not start"
        t, p, q = _poses(n=2400, rate=300.0)  # 8 s of 30 bodies: ~40 MB of states, past what loopback buffers hold
        status_times = []
        start = time.monotonic()
        for i in range(len(t)):
            for b in BODIES:  # blocking puts: nothing lost at the source
                client.put(f"mocap/{b}/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP,
                           congestion_control=zenoh.CongestionControl.BLOCK)
            if i % 150 == 0:
                t_ask = time.monotonic()
                ok, err = get(client, "posedot/@status")
                status_times.append(time.monotonic() - t_ask)
                assert len(ok) == 1 and not err, (ok, err, status_times)
            while time.monotonic() - start < (i + 1) / 300.0:
                time.sleep(0.0005)
        total = len(BODIES) * len(t)
        wait_for(lambda: sum(b["received"] for b in service.status()["bodies"].values()) == total, timeout=30, what="every pose received")
        wait_for(lambda: len(normal.messages("norm")) >= 0.99 * len(t), timeout=30, what="the normal subscriber's estimates")
        status = service.status()
        assert status["counters"].get("dropped_queue", 0) == 0 and status["health"] == "ok"
        assert max(status_times) < 1.0, status_times
        assert sum(b["estimated"] for b in status["bodies"].values()) == total
        assert replies and all(err is None for _, err in replies), replies[:3]
        assert len(slow_got) < len(BODIES) * len(t)  # the slow link was behind: it did not get everything in time
        assert [m["seq"] for m in normal.messages("norm")] == list(range(len(normal.messages("norm"))))
        # once it catches up, the slow link sees its gaps by seq (at the next state) and fetches them from the history
        tell_peer("slow", "catch-up")
        wait_for(lambda: quiet_for(1.0, slow_got), timeout=60, what="the slow subscriber drained")
        client.put("mocap/norm/pose", msgpack.packb({"t": float(t[-1]) + 1.0, "p": [0.0, 0, 0], "q": [1.0, 0, 0, 0]}), encoding=MP)
        wait_for(lambda: slow_got[-1][1] == len(t), what="the slow subscriber's next state")
        last: dict = {}
        for key, seq_b, t_b in slow_got:
            seq_a, t_a = last.get(key, (seq_b - 1, None))
            assert seq_b > seq_a, "seq goes up per body"
            if seq_b > seq_a + 1 and t_a is not None:
                break  # the first gap
            last[key] = seq_b, t_b
        else:
            raise AssertionError(f"the slow subscriber lost nothing: {len(slow_got)} of {total}")
        ok, err = get(query_session, f"{key}?_time=]{t_a!r}..{t_b!r}[")
        assert not err and [m["seq"] for _, m in ok] == list(range(seq_a + 1, seq_b))
    finally:
        for role, peer in peers.items():
            if peer.poll() is None:
                tell_peer(role, "stop")
        for peer in peers.values():
            try:
                peer.wait(timeout=60)
            except subprocess.TimeoutExpired:
                peer.kill()
                peer.wait()
        for s in (normal_session, query_session):
            s.close()


def test_a_thread_that_dies_makes_the_service_unhealthy(lab, monkeypatch):  # noqa: F811
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    settle(client)

    def boom(*_):
        raise RuntimeError("injected fault")

    monkeypatch.setattr(service.input, "take", boom)  # the worker's loop itself raises: the thread dies
    wait_for(lambda: service.health.startswith("unhealthy"), timeout=5, what="the watchdog")
    (_, status), = get(client, "posedot/@status")[0]
    assert status["health"] == "unhealthy: thread worker died"
    wait_for(lambda: not [r for r in client.liveliness().get("posedot/@alive/*") if r.ok], what="the token withdrawn")


def test_a_stalled_worker_leaves_status_answering_and_is_found(lab):  # noqa: F811
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "WATCHDOG__STALL_TIMEOUT": "1.0"})
    settle(client)
    with service.lock:  # the worker blocks on the lock with its first cycle: no progress with work waiting
        client.put("mocap/s/pose", msgpack.packb({"t": 1.0, **GOOD}), encoding=MP)
        t0 = time.monotonic()
        (_, status), = get(client, "posedot/@status")[0]
        assert time.monotonic() - t0 < 0.5 and status["busy"] is True
        wait_for(lambda: service.health.startswith("unhealthy"), timeout=5, what="the stall found")
    assert "made no progress" in service.health  # the worker, or the history folder: both wait for the lock


def test_posedot_serve_exits_non_zero_when_a_thread_dies(tmp_path):
    port = free_port()
    script = (  # the worker's loop raises on its 200th pass (under a second): its thread dies
        "import sys\n"
        "from posedot_service import ingest\n"
        "real = ingest.InputQueue.take\n"
        "def take(self, stamp_id):\n"
        "    self.passes = getattr(self, 'passes', 0) + 1\n"
        "    if self.passes > 200:\n"
        "        raise RuntimeError('injected fault')\n"
        "    return real(self, stamp_id)\n"
        "ingest.InputQueue.take = take\n"
        "from posedot_service.run import serve\n"
        f"sys.exit(serve(listen=['{endpoint(port)}']))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    try:
        assert proc.wait(timeout=60) == 3
        assert "unhealthy, exiting: thread worker died" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_idle_bodies_are_evicted_and_their_slots_serve_new_bodies(lab):  # noqa: F811
    """max_bodies 2, history and idle timeout 1 s: a body silent for a second makes room, cleanly."""
    service, client = lab({"ESTIMATOR__MODES": '["centered"]', "HISTORY__MAX_BODIES": "2", "HISTORY__DURATION": "1.0"})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=120)

    def send(body, rows):
        client.put(f"mocap/{body}/pose", msgpack.packb({"t": t[rows].tolist(), "p": p[rows].tolist(), "q": q[rows].tolist()}), encoding=MP)

    send("old", slice(0, 60))
    send("keep", slice(0, 2))
    wait_for(lambda: set(service.status()["bodies"]) == {"old", "keep"}, what="two bodies")
    old_slot = service.bodies.tracks["old"].slot
    send("refused", slice(0, 10))  # past max_bodies
    wait_for(lambda: service.status()["counters"].get("rejected_body_samples") == 10, what="the third body refused")
    for k in range(2, 120):  # "keep" goes on, a pose every 20 ms; "old" is silent
        send("keep", slice(k, k + 1))
        time.sleep(0.02)
        if service.status()["counters"].get("evicted_bodies"):
            break
    wait_for(lambda: service.status()["counters"].get("evicted_bodies") == 1, timeout=5, what="the idle body evicted")
    assert "keep" in service.status()["bodies"]
    # its pending centred estimates went out before it was forgotten
    assert len(out.messages("old")) == 60
    send("new", slice(0, 120))
    wait_for(lambda: len(out.messages("new")) >= 100, what="the new body's estimates")
    status = service.status()
    assert set(status["bodies"]) == {"keep", "new"} and service.bodies.tracks["new"].slot == old_slot
    ok, err = get(client, "posedot/old/state?_time=[..]")
    assert not ok and not err  # its history went with it
    service.stop()  # flushes the new body's last centred estimates
    wait_for(lambda: len(out.messages("new")) == 120, what="the new body's last estimates")
    _check_against_batch(out.messages("new"), t, p, q, 0.1, "centered")  # the reused slot started afresh
    disk = DiskHistory(service.disk_file.path, 600.0, 10**6, 1 << 30)
    assert disk.open()
    assert {body for _, body, *_ in disk.load()} == {"keep", "new"}  # and its chunks went from the disk too
    disk.close()
