"""The durable history: read back after a restart (SIGTERM: everything; SIGKILL: all but the last second), a damaged
file set aside at start with what it still holds, and retention on disk."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from posedot_service.disk import DiskHistory
from posedot_service.disk_child import encode, read_frames
from posedot_service.disk_process import DiskProcess
from posedot_service.disk_writer import DiskWriter, Pending

from zenoh_helpers import config, endpoint, free_port, get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")


def _serve(tmp_path, port, instance="durable", modes='["causal"]', window="0.1", method="window"):
    how = {"POSEDOT_ESTIMATOR__WINDOW": window} if method == "window" else {"POSEDOT_ESTIMATOR__METHOD": method}
    env = {**os.environ, "POSEDOT_INSTANCE": instance, "POSEDOT_HISTORY__DIR": str(tmp_path / "history"),
           "POSEDOT_ESTIMATOR__MODES": modes, **how, "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    return subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", endpoint(port)], env=env,
                            stderr=subprocess.PIPE, text=True)


def _status(client):
    replies = [json.loads(r.ok.payload.to_string()) for r in client.get("posedot/@status", timeout=2.0) if r.ok]
    return replies[0] if replies and replies[0]["health"] == "ok" else None


def _send(client, body, t):
    p = np.stack([np.sin(t - t[0]), np.cos(t - t[0]), 0.1 * (t - t[0])], axis=1)
    for i in range(len(t)):
        client.put(f"mocap/{body}/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": [1.0, 0, 0, 0]}), encoding=MP,
                   congestion_control=zenoh.CongestionControl.BLOCK)


def _times(client, body, what):
    ok, err = get(client, f"posedot/{body}/{what}?_time=[..];limit=10000")
    assert not err, err
    return [m["t"] for _, m in ok]


def _stop(proc, sig):
    proc.send_signal(sig)
    proc.wait(timeout=60)


@pytest.fixture
def served(tmp_path):
    procs, clients = [], []

    def start(**kw):
        port = free_port()
        proc = _serve(tmp_path, port, **kw)
        client = zenoh.open(config(connect=endpoint(port)))
        procs.append(proc)
        clients.append(client)
        settle(client, timeout=60)
        wait_for(lambda: _status(client), timeout=120, what="the service ready (kernels, history read back)")
        return proc, client

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for client in clients:
        client.close()


def test_after_a_sigterm_restart_every_pose_and_state_is_answered_and_seq_goes_on(served):
    proc, client = served()
    t = 1_700_000_000.0 + np.arange(400) / 200.0
    _send(client, "a", t[:300])
    wait_for(lambda: len(_times(client, "a", "state")) == 300, what="300 states")
    _stop(proc, signal.SIGTERM)
    proc, client = served()
    assert _times(client, "a", "pose") == t[:300].tolist()
    assert _times(client, "a", "state") == t[:300].tolist()
    _send(client, "a", t[300:])
    wait_for(lambda: len(_times(client, "a", "state")) == 400, what="the states after the restart")
    ok, _ = get(client, "posedot/a/state?_time=[..];limit=10000")
    assert [m["seq"] for _, m in ok] == list(range(400))  # numbering goes on where it stopped
    assert _status(client)["history"]["durable"] is True


def _writer_pid(proc) -> int:
    """The history writer process that proc started (waits for it: it starts with the first fold)."""
    def find():
        for entry in os.listdir("/proc"):
            try:
                if entry.isdigit() and int(open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()[1]) == proc.pid \
                        and b"disk_child" in open(f"/proc/{entry}/cmdline", "rb").read():
                    return int(entry)
            except (OSError, IndexError, ValueError):
                continue
        return None
    return wait_for(find, what="the history writer process")


def _states(client, body, mode):
    ok, err = get(client, f"posedot/{body}/state?_time=[..];limit=10000;mode={mode}")
    assert not err, err
    return [m for _, m in ok]


def _same_states(before, after, what):
    """The states read back equal those published: every field to 1e-9 of its largest, t, seq and valid exactly."""
    assert [(m["t"], m["seq"], m["valid"], m["n"]) for m in after] == [(m["t"], m["seq"], m["valid"], m["n"]) for m in before], what
    for key in ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha", "p", "q"):
        x = np.array([m[key] for m in before], dtype=float)
        y = np.array([m[key] for m in after], dtype=float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), (what, key)
        scale = max(np.nanmax(np.abs(x)), 1e-300)
        assert np.nanmax(np.abs(x - y)) <= 1e-9 * scale, (what, key, np.nanmax(np.abs(x - y)) / scale)


@pytest.mark.parametrize("method", ["window", "smoother"])
def test_states_read_back_equal_those_published_across_restarts_gaps_and_dropouts_in_both_modes(served, method):
    """Only the poses and each state's time and seq are on disk: the states are re-estimated at start, segment by
    segment (each start of the service is one), and must come back as they were published."""
    modes = '["causal", "centered"]'
    proc, client = served(modes=modes, method=method)
    t = 1_700_000_000.0 + np.arange(900) / 200.0
    t[600:] += 0.5  # a gap longer than the window: the stream splits
    _send(client, "g", t[:300])
    client.put("mocap/g/pose", msgpack.packb({"t": float(t[300]) - 0.001, "p": None, "q": None}), encoding=MP)  # a dropout
    wait_for(lambda: len(_states(client, "g", "causal")) == 300, what="the first run's states")
    _stop(proc, signal.SIGTERM)  # the centred states still pending are flushed: published, and stored
    proc, client = served(modes=modes, method=method)
    _send(client, "g", t[300:700])  # the second run: its engine starts fresh at t[300]
    wait_for(lambda: len(_states(client, "g", "causal")) == 700, what="the second run's states")
    before = {m: _states(client, "g", m) for m in ("causal", "centered")}
    time.sleep(1.5)  # a SIGKILL may cost the last second: let that second pass
    proc.kill()  # SIGKILL: the centred states pending at the kill were never published
    proc.wait()
    proc, client = served(modes=modes, method=method)
    for mode in ("causal", "centered"):
        after = _states(client, "g", mode)
        _same_states(before[mode], after, mode)
    assert _status(client)["counters"].get("history_not_restored", 0) == 0


def test_states_stored_under_other_estimator_settings_are_not_passed_off_as_these(served):
    proc, client = served()
    t = 1_700_000_000.0 + np.arange(200) / 200.0
    _send(client, "s", t)
    wait_for(lambda: len(_times(client, "s", "state")) == 200, what="the states")
    _stop(proc, signal.SIGTERM)
    proc, client = served(window="0.05")
    assert _times(client, "s", "pose") == t.tolist() and _times(client, "s", "state") == []
    status = _status(client)
    assert "estimator settings changed" in status["history"]["problem"] and status["counters"]["history_states_not_restored"] == 200
    _stop(proc, signal.SIGTERM)
    proc, client = served(window="0.05")  # and they stay gone: not re-estimated under the new settings next time
    assert _times(client, "s", "state") == [] and _status(client)["history"]["problem"] is None


@pytest.mark.parametrize("writer_too", [False, True], ids=["service", "service-and-writer"])
def test_after_a_sigkill_everything_older_than_a_second_before_the_kill_is_answered(served, writer_too):
    proc, client = served()
    sent = []
    end = time.time() + 3.0
    while time.time() < end:  # poses stamped with the wall clock, as they go out
        now = time.time()
        _send(client, "k", np.array([now]))
        sent.append(now)
        time.sleep(0.004)
    writer = _writer_pid(proc)
    proc.kill()
    if writer_too:  # as a container's kill does: the writer gets no time to commit what it holds
        os.kill(writer, signal.SIGKILL)
    killed = time.time()
    proc.wait()
    proc, client = served()
    kept = set(_times(client, "k", "pose"))
    old = [s for s in sent if s < killed - 1.0]
    assert len(old) > 100 and all(s in kept for s in old), f"{sum(s not in kept for s in old)} of {len(old)} lost"
    states = set(_times(client, "k", "state"))
    assert all(s in states for s in old)


def test_a_writer_that_dies_is_started_again_and_what_it_lost_is_counted(served):
    proc, client = served()
    t = 1_700_000_000.0 + np.arange(600) / 200.0
    _send(client, "w", t[:200])
    wait_for(lambda: _status(client)["history"]["written_rows"] == 401, what="200 poses, their states and a start marker committed")
    first = _writer_pid(proc)
    os.kill(first, signal.SIGKILL)
    _send(client, "w", t[200:400])  # while it dies: into its pipe (lost, counted) or waiting for the next one
    wait_for(lambda: len(_times(client, "w", "state")) == 400, what="the states")  # memory holds them all
    wait_for(lambda: _status(client)["counters"].get("history_disk_errors"), what="the death counted")
    _send(client, "w", t[400:])  # to a new writer (started at most 5 s after the last)
    wait_for(lambda: _status(client)["history"]["written_rows"] >= 801, timeout=20, what="the last poses and states committed")
    second = _writer_pid(proc)
    assert second != first
    dropped = _status(client)["counters"].get("history_disk_dropped_rows", 0)
    _stop(proc, signal.SIGTERM)
    proc, client = served()
    kept = set(_times(client, "w", "pose"))
    assert set(t[:200]) <= kept and set(t[400:]) <= kept, second  # before the death, and after the restart
    assert 2 * sum(x not in kept for x in t[200:400]) <= dropped  # what the dying writer lost, counted (with its states)
    assert set(_times(client, "w", "state")) <= set(t.tolist())


def test_a_truncated_store_starts_with_what_is_readable_and_says_so(served, tmp_path):
    proc, client = served()
    t = 1_700_000_000.0 + np.arange(600) / 200.0
    for k in range(3):  # three commits at least: chunks to lose and chunks to keep
        _send(client, "d", t[200 * k : 200 * (k + 1)])
        wait_for(lambda k=k: len(_times(client, "d", "pose")) == 200 * (k + 1), what="poses folded")
        time.sleep(0.6)
    _stop(proc, signal.SIGTERM)
    path = tmp_path / "history" / "posedot.sqlite3"
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        fh.truncate(size * 2 // 3)
    proc, client = served()
    history = _status(client)["history"]
    assert history["durable"] is True and "was damaged" in history["problem"] and "recovered" in history["problem"], history
    kept = _times(client, "d", "pose")
    assert set(kept) <= set(t.tolist())  # what comes back is what was sent
    assert any(p.name.startswith("posedot.sqlite3.damaged-") for p in path.parent.iterdir())
    _send(client, "e", t[:50])  # and it goes on
    wait_for(lambda: len(_times(client, "e", "state")) == 50, what="new states after the damaged start")


def test_a_file_that_is_not_a_database_is_set_aside(tmp_path):
    path = tmp_path / "h.sqlite3"
    path.write_bytes(b"not a database" * 100)
    disk = DiskHistory(path, 600.0, 1000, 1 << 30)
    assert disk.open() and "was damaged" in disk.problem and "0 of 0 chunks" in disk.problem
    disk.close()


def _chunk(t0, n, ns=False, width=8):
    keys = (np.arange(n) * 10_000_000 + t0).astype(np.int64) if ns else t0 + np.arange(n) * 0.01
    return keys, np.arange(n * width, dtype=np.float64).reshape(n, width)


def test_the_store_reads_back_what_it_wrote_and_skips_a_damaged_chunk(tmp_path):
    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    assert disk.open() and disk.problem is None
    k1, r1 = _chunk(10.0, 5)
    k2, r2 = _chunk(10.05, 5)
    k3, r3 = _chunk(1_700_000_000_000_000_000, 4, ns=True)
    disk.write([("pose", "a", k1, r1), ("pose", "b", k3, r3)])
    disk.write([("pose", "a", k2, r2)])
    got = {(kind, body): (ns, keys, rows) for kind, body, ns, keys, rows in disk.load()}
    assert got[("pose", "a")][1].tolist() == np.concatenate([k1, k2]).tolist()
    assert np.array_equal(got[("pose", "a")][2], np.concatenate([r1, r2]))
    assert got[("pose", "b")][0] is True and got[("pose", "b")][1].dtype == np.int64 and got[("pose", "b")][1].tolist() == k3.tolist()
    disk.db.execute("UPDATE chunks SET rows = zeroblob(length(rows)) WHERE body = 'a' AND n = 5 AND id = 1")
    got = {(kind, body): keys for kind, body, ns, keys, rows in disk.load()}
    assert got[("pose", "a")].tolist() == k2.tolist() and disk.skipped == 1
    disk.close()


def test_folds_sent_as_frames_are_written_by_body_across_renamed_slots_and_forgets(tmp_path):
    from collections import Counter

    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    disk.open()
    writer = Pending(1 << 30, Counter())
    rng = np.random.default_rng(5)
    sent: dict = {}

    def fold(names, n, t0, ns=False):
        slots = rng.integers(0, len(names), n)
        keys = np.empty(n, np.int64 if ns else np.float64)
        for s in range(len(names)):  # each slot's keys increase, across folds too
            mine = slots == s
            keys[mine] = (t0 + np.arange(mine.sum()) * 1000) if ns else t0 + np.arange(mine.sum()) * 1e-3
        rows = rng.normal(size=(n, 8))
        for s, name in enumerate(names):
            if name is None:  # a slot that lost its body: its rows are not written
                continue
            old = sent.get(("pose", name), (keys[:0], rows[:0]))
            sent[("pose", name)] = np.concatenate([old[0], keys[slots == s]]), np.concatenate([old[1], rows[slots == s]])
        writer.submit([("pose", slots, keys, rows)], list(names))

    fold(["a", "b"], 300, 1.0)
    fold(["a", "b"], 200, 2.0)
    fold(["a", "b", "c"], 100, 3.0)  # a new slot: the names differ, so a new commit
    writer.forget("b")
    sent.pop(("pose", "b"))
    fold(["a", None, "c"], 50, 4.0)
    fold(["d"], 40, 7_000_000_000, ns=True)
    frames = io.BytesIO(b"".join(bytes(memoryview(b).cast("B")) for item in writer.take() for b in encode(item)))
    child = DiskWriter(disk, 1 << 30, Counter())  # what the writer process makes of the frames the service sends
    read_frames(frames, child)
    child.finish()
    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    disk.open()
    got = {(kind, body): (keys, rows) for kind, body, ns, keys, rows in disk.load()}
    assert sorted(got) == sorted(sent)
    for key, (keys, rows) in sent.items():
        assert got[key][0].dtype == keys.dtype and np.array_equal(got[key][0], keys) and np.array_equal(got[key][1], rows)
    disk.close()


@pytest.mark.parametrize("wait", [0.0, 0.1, 0.6])
def test_a_writer_killed_mid_commit_loses_nothing_uncounted(tmp_path, wait):
    from collections import Counter

    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    assert disk.open()
    counters = Counter()
    proxy = DiskProcess(disk, 1 << 30, counters)
    n = 0
    for k in range(20):
        keys = 1000.0 + k + np.arange(50) / 100.0
        proxy.submit([("pose", np.zeros(50, np.int64), keys, np.ones((50, 8)))], ["a"])
        n += 50
    proxy._send(proxy.take())
    time.sleep(wait)
    os.kill(proxy._child.pid, signal.SIGKILL)
    proxy._child.wait()
    proxy._stop_writer()
    on_disk = sum(len(keys) for _, _, _, keys, _ in disk.load())
    assert on_disk + counters["history_disk_dropped_rows"] >= n and counters["history_disk_dropped_rows"] <= n
    disk.close()


def test_a_hung_writer_never_holds_the_sender_past_its_watchdog_and_is_replaced(tmp_path, monkeypatch):
    from collections import Counter

    from posedot_service import disk_process

    monkeypatch.setattr(disk_process, "_STUCK_AFTER", 1.0)
    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    assert disk.open()
    counters = Counter()
    proxy = DiskProcess(disk, 1 << 30, counters)
    beats = []
    proxy._beat = lambda: beats.append(time.monotonic())
    proxy.submit([("pose", np.zeros(10, np.int64), 1000.0 + np.arange(10) / 100.0, np.ones((10, 8)))], ["a"])
    proxy._send(proxy.take())  # starts the writer
    hung = proxy._child
    os.kill(hung.pid, signal.SIGSTOP)  # as a writer blocked on a dead disk would be
    try:
        for k in range(40):  # ~2.6 MB: far more than a pipe holds
            proxy.submit([("pose", np.zeros(8000, np.int64), 2000.0 + k + np.arange(8000) * 1e-4, np.ones((8000, 8)))], ["a"])
        start = time.monotonic()
        proxy._send(proxy.take())
        took = time.monotonic() - start
    finally:
        if hung.poll() is None:
            os.kill(hung.pid, signal.SIGCONT)
    assert 1.0 <= took < 5.0 and len(beats) >= 4  # it gave up after _STUCK_AFTER, beating all the while
    assert counters["history_disk_errors"] == 1 and counters["history_disk_dropped_rows"] >= 40 * 8000
    assert hung.poll() is not None and proxy._child is None  # killed; the next send starts another
    disk.close()


def test_a_body_whose_clock_went_back_keeps_only_its_newest_timeline(tmp_path):
    disk = DiskHistory(tmp_path / "h.sqlite3", 600.0, 100_000, 1 << 30)
    disk.open()
    disk.write([("pose", "a", *_chunk(100.0, 5))])
    disk.write([("pose", "a", *_chunk(0.0, 3))])
    (_, _, _, keys, _), = disk.load()
    assert keys.tolist() == _chunk(0.0, 3)[0].tolist()
    disk.close()


def test_retention_on_disk_by_age_count_and_bytes(tmp_path):
    disk = DiskHistory(tmp_path / "h.sqlite3", 1.2, 12, 1 << 30)
    disk.open()
    for k in range(10):  # chunks of 5 rows 0.05 s apart
        disk.write([("pose", "a", *_chunk(100.0 + 0.05 * k, 5)), ("pose", "b", *_chunk(100.0 + 0.5 * k, 5))])
    disk.trim()
    rows = {body: n for body, n in disk.db.execute("SELECT body, SUM(n) FROM chunks GROUP BY body")}
    assert rows["a"] == 15  # at most 12 rows newer than a chunk: the last three chunks
    assert rows["b"] == 15  # chunks ending within 1.2 s of the newest (104.54): those from 103.5, 104.0 and 104.5
    for k in range(200):
        disk.write([("pose", f"c{k}", *_chunk(100.0, 200))])  # 12.8 kB each
    disk.max_bytes = disk.used_bytes() // 2
    disk.trim()
    left = disk.db.execute("SELECT COUNT(*) FROM chunks WHERE body LIKE 'c%'").fetchone()[0]
    assert disk.used_bytes() <= disk.max_bytes and 50 < left < 150  # the oldest went, about half of them
    disk.close()


def test_a_second_service_on_the_same_file_keeps_memory_only_and_says_why(tmp_path):
    first = DiskHistory(tmp_path / "h.sqlite3", 600.0, 1000, 1 << 30)
    second = DiskHistory(tmp_path / "h.sqlite3", 600.0, 1000, 1 << 30)
    assert first.open()
    assert not second.open() and "in use by another posedot" in second.problem
    first.close()
    assert second.open()
    second.close()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=st.lists(st.tuples(st.floats(0, 1), st.binary(min_size=1, max_size=300)), min_size=1, max_size=4),
       cut=st.one_of(st.none(), st.floats(0.05, 1)))
@example(damage=[(0.748046875, b"$")], cut=None)  # found by a CI run: load()'s GROUP BY failed on a damaged index
@example(damage=[(0.748046875, b"\x00")], cut=None)  # and the same index gave a chunk the body None
def test_a_damaged_file_never_stops_the_start_and_gives_back_only_what_was_written(tmp_path_factory, damage, cut):
    path = tmp_path_factory.mktemp("damaged") / "h.sqlite3"
    disk = DiskHistory(path, 1e6, 10**6, 1 << 30)
    disk.open()
    for c in range(30):  # each row tells its key: whatever comes back can be checked
        keys = 100.0 + c * 0.1 + np.arange(10) * 0.01
        disk.write([("pose", f"b{b}", keys + b, np.repeat((keys + b)[:, None], 8, axis=1)) for b in range(3)])
    disk.close()
    data = bytearray(path.read_bytes())
    for at, junk in damage:
        k = int(at * (len(data) - 1))
        data[k : k + len(junk)] = junk
    if cut is not None:
        data = data[: int(cut * len(data))]
    path.write_bytes(bytes(data))
    again = DiskHistory(path, 1e6, 10**6, 1 << 30)
    again.open()  # never raises
    if again.db is not None:
        for _, body, _, keys, rows in again.load():
            assert body in {"b0", "b1", "b2"} and np.array_equal(rows, np.repeat(keys[:, None], 8, axis=1))
            assert np.all(np.diff(keys) > 0)
    again.close()


@pytest.mark.parametrize("method", ["window", "smoother"])
@pytest.mark.parametrize("mode", ["causal", "centered"])
def test_a_segment_whose_start_retention_trimmed_gives_back_the_states_its_poses_determine(method, mode):
    """The oldest segment after retention has no start marker: restore keeps the states whose estimate the kept
    poses still determine as published (a window's length in, or the smoother's settle time), equal to 1e-9."""
    import posedot
    from posedot.smoother_settings import settle_time
    from posedot.synthetic import truth
    from posedot_service.restore import reestimated
    from posedot_service.settings_estimator import EstimatorSettings

    settings = EstimatorSettings(modes=[mode], **({"window": 0.1} if method == "window" else {"method": "smoother"}))
    t = 1_700_000_000.0 + np.arange(7000) / 200.0  # 35 s: past the adaptive smoother's settle time (~20 s)
    tr = truth(t - t[0])
    published = posedot.estimate(t, tr["p"], tr["q"], mode=mode, **settings.window_kwargs())  # the whole segment
    cut = 500  # retention took the first 500 poses and the segment's start marker
    rows = np.concatenate([tr["p"], tr["q"], np.ones((len(t), 1))], axis=1)[cut:]
    keys, got = reestimated(settings, mode, False, t[cut:], rows, np.zeros(0), t[cut:], np.arange(cut, len(t)).astype(float))
    first = t[cut] + (settle_time(None, settings.span(mode)) if method == "smoother" else 0.1)
    expect = t[cut:][t[cut:] >= first]
    assert np.array_equal(keys, expect), (len(keys), len(expect))  # before the fix: the last pose's state alone
    at = np.searchsorted(t, keys)
    for j, name in enumerate(("v", "omega", "a", "alpha")):
        want = getattr(published, name)[at]
        assert np.nanmax(np.abs(got[:, 3 * j:3 * j + 3] - want)) <= 1e-9 * np.nanmax(np.abs(want)), name
