"""posedot replay and posedot query against a live service, on a real recording."""

import csv
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

import posedot
from posedot.compare import compare_gyro, interior
from posedot.recordings import read_pose_csv
from posedot_service import Service, load_settings
from posedot_service.tools import watch

from zenoh_helpers import Collector, config, endpoint, free_port, settle, wait_for

DATA = Path(__file__).parent / "data"


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "posedot", *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def live():
    port = free_port()
    env = {"POSEDOT_INSTANCE": f"tools{port}", "POSEDOT_IMU__broad__LEVER_ARM": "[0, 0, 0]", "POSEDOT_HISTORY__QUERY_CAP": "100000",
           # these tests count every live state of a full-speed replay: block, not drop, on a loaded machine
           "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    server = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), server)
    service.start()
    wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")
    client = zenoh.open(config(connect=endpoint(port)))
    settle(client)
    yield service, client, endpoint(port)
    if service._running.is_set():
        service.stop()
    client.close()
    server.close()


def test_replay_broad_through_the_live_service_and_check_the_virtual_gyroscope(live):
    service, client, ep = live
    out = Collector(client, "posedot/*/state")
    settle(client)
    proc = cli("replay", DATA / "broad_15_excerpt.csv", "--body", "broad", "--speed", "0", "--connect", ep)
    assert proc.returncode == 0 and "sent 6286 poses" in proc.stderr, proc.stderr
    tab = read_pose_csv(DATA / "broad_15_excerpt.csv", extra_columns=("gx", "gy", "gz"))
    n_valid = int(tab.present.sum())
    wait_for(lambda: len(out.messages("broad")) >= n_valid - 20, timeout=60, what="the replayed estimates")
    service.stop()  # the last centred estimates come with the flush
    wait_for(lambda: len(out.messages("broad")) == n_valid, what="every estimate")
    msgs = out.messages("broad")
    assert [m["t"] for m in msgs] == tab.t[tab.present].tolist()
    # the virtual gyroscope (IMU frame = body frame here) against the real one
    est = posedot.estimate(tab.t, np.nan_to_num(tab.p), np.where(tab.present[:, None], tab.q, [1, 0, 0, 0]), valid=tab.present)
    live_gyro = np.full((len(tab.t), 3), np.nan)
    live_gyro[tab.present] = [m["imu"]["gyro"] for m in msgs]
    np.testing.assert_allclose(live_gyro[est.valid], est.omega[est.valid], rtol=0, atol=1e-9 * np.abs(est.omega[est.valid]).max())
    real = np.stack([tab.extra[c] for c in ("gx", "gy", "gz")], axis=1)
    live_est = est.take(slice(None))
    live_est.omega = live_gyro
    rms = compare_gyro(live_est, real, interior(est)).rms
    assert rms == pytest.approx(compare_gyro(est, real).rms, rel=1e-9)
    # and the figure `posedot compare` prints for this excerpt at the same window (3 decimals)
    line = [ln for ln in cli("compare", DATA / "broad_15_excerpt.csv", "--window", "0.1", "--t-offset", "0").stdout.splitlines() if ln.strip().startswith("0.1 ")][0]
    assert rms == pytest.approx(float(line.split()[2]), abs=5e-4)


def test_query_history_and_reestimate_as_csv_and_json(live):
    service, client, ep = live
    out = Collector(client, "posedot/*/state")
    settle(client)
    assert cli("replay", DATA / "broad_07_excerpt.csv", "--body", "rot", "--speed", "0", "--connect", ep).returncode == 0
    tab = read_pose_csv(DATA / "broad_07_excerpt.csv")
    wait_for(lambda: len(out.messages("rot")) >= len(tab.t) - 20, timeout=60, what="estimates")
    lo, hi = float(tab.t[1000]), float(tab.t[1999])
    proc = cli("query", "rot", "--from", repr(lo), "--to", repr(hi), "--connect", ep)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.reader(io.StringIO(proc.stdout)))
    header, rows = rows[0], rows[1:]
    assert header[:4] == ["body", "t", "valid", "n"] and len(rows) == 1000
    assert [float(r[1]) for r in rows] == tab.t[1000:2000].tolist()
    sent = {m["t"]: m for m in out.messages("rot")}
    col = header.index("omega_x")
    np.testing.assert_allclose([float(r[col]) for r in rows], [sent[t]["omega"][0] for t in tab.t[1000:2000]], rtol=1e-9)
    # re-estimated with another window, as JSON lines
    proc = cli("query", "rot", "--from", repr(lo), "--to", repr(hi), "--window", "0.02", "--format", "json", "--connect", ep)
    assert proc.returncode == 0, proc.stderr
    msgs = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(msgs) == 1000 and all(m["window"] == 0.02 for m in msgs)
    ref = posedot.estimate(tab.t, tab.p, tab.q, window=0.02)
    got = np.array([m["omega"] for m in msgs], dtype=float)
    np.testing.assert_allclose(got, ref.omega[1000:2000], rtol=0, atol=1e-9 * np.abs(ref.omega).max())
    # a body the service does not know
    proc = cli("query", "nobody", "--connect", ep)
    assert proc.returncode == 1 and "no estimates" in proc.stderr


def test_watch_shows_a_row_per_body(live):
    service, client, ep = live
    gen = subprocess.Popen([sys.executable, "-m", "posedot", "simulate", "--bodies", "2", "--rate", "100", "--duration", "3", "--connect", ep])
    try:
        wait_for(lambda: len(service.status()["bodies"]) == 2 and all(b["received"] > 20 for b in service.status()["bodies"].values()),
                 timeout=60, what="both simulated bodies streaming")
        proc = cli("watch", "--count", "3", "--interval", "0.3", "--connect", ep)
    finally:
        gen.wait(timeout=60)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.split("posedot watch")[-1].splitlines()
    rows = [ln for ln in last if ln.startswith("body0")]
    assert [r.split()[0] for r in rows] == ["body000", "body001"]
    rate, age, speed, spin, latency = (float(v) for v in rows[0].split()[2:7])
    assert rate > 0 and 0 <= age < 30 and speed > 0 and spin > 0 and latency >= 0  # a rate's size is a benchmark's business
    assert "latency ms" in last[1] and "rejected" in last[1] and "age s" in last[1]


def test_simulate_waits_for_a_warming_service_and_says_so(live):
    """Poses sent while the service compiles its kernels would wait in its queue: simulate waits for health "ok"
    within --wait, saying why, and exits 1 naming the health it saw when it does not come."""
    import threading

    service, client, ep = live
    service.warm.clear()  # as while compiling
    try:
        gen = subprocess.run([sys.executable, "-m", "posedot", "simulate", "--bodies", "1", "--rate", "100", "--duration", "0.2",
                              "--connect", ep, "--wait", "2"], capture_output=True, text=True, timeout=120)
        assert gen.returncode == 1 and "warming up" in gen.stderr and "'warming'" in gen.stderr, gen.stderr
        assert "body000" not in service.status()["bodies"]
        threading.Timer(15.0, service.warm.set).start()  # past the simulator's imports, even on a loaded machine
        gen = subprocess.run([sys.executable, "-m", "posedot", "simulate", "--bodies", "1", "--rate", "100", "--duration", "0.2",
                              "--connect", ep, "--wait", "60"], capture_output=True, text=True, timeout=120)
        assert gen.returncode == 0 and "warming up" in gen.stderr, gen.stderr
        wait_for(lambda: service.status()["bodies"].get("body000", {}).get("received", 0) == 20, timeout=30, what="its poses in")
    finally:
        service.warm.set()


def test_watch_shows_the_last_state_of_a_body_that_stopped(live):
    """No live state comes for a body whose stream ended before watch began: its row shows the newest retained one."""
    service, client, ep = live
    gen = subprocess.run([sys.executable, "-m", "posedot", "simulate", "--bodies", "1", "--rate", "100", "--duration", "1",
                          "--connect", ep], timeout=120)
    assert gen.returncode == 0
    wait_for(lambda: service.status()["bodies"].get("body000", {}).get("received", 0) >= 90, timeout=30, what="the stream in")
    proc = cli("watch", "--count", "1", "--connect", ep)
    assert proc.returncode == 0, proc.stderr
    row = next(ln for ln in proc.stdout.splitlines() if ln.startswith("body000"))
    speed, spin = (float(v) for v in row.split()[4:6])
    assert speed > 0 and spin > 0, row


def test_watch_shows_every_instance():
    ports = [free_port(), free_port()]
    servers, services = [], []
    for k, port in enumerate(ports):
        servers.append(zenoh.open(config(listen=endpoint(port), service=True)))
        services.append(Service(load_settings(env={"POSEDOT_INSTANCE": f"watch-{k}-{port}"}), servers[-1]))
        services[-1].start()
    client = zenoh.open(config(connect=[endpoint(p) for p in ports]))
    try:
        wait_for(lambda: len([r for r in client.liveliness().get("posedot/@alive/*") if r.ok]) == 2, what="both instances")
        client.put("mocap/seen/pose", json.dumps({"t": 1.0, "p": [0, 0, 0], "q": [1, 0, 0, 0]}), encoding=zenoh.Encoding.APPLICATION_JSON)
        wait_for(lambda: all("seen" in s.status()["bodies"] for s in services), what="the pose at both instances")
        out = io.StringIO()
        watch(client, count=1, out=out)
        rows = [ln.split() for ln in out.getvalue().splitlines() if ln.startswith("seen")]
        assert sorted(r[1] for r in rows) == sorted(f"watch-{k}-{p}" for k, p in enumerate(ports))
    finally:
        client.close()
        for service, server in zip(services, servers):
            service.stop()
            server.close()


@pytest.mark.parametrize("command", [("replay", DATA / "broad_07_excerpt.csv"), ("query", "b"), ("watch", "--count", "1"),
                                     ("simulate", "--duration", "1")])
def test_client_commands_without_a_service_exit_1_within_the_wait(command):
    ep = endpoint(free_port())  # nothing listens there
    start = time.monotonic()
    proc = cli(*command, "--connect", ep, "--wait", "1", timeout=60)
    elapsed = time.monotonic() - start
    assert proc.returncode == 1 and ep in proc.stderr and "no posedot service" in proc.stderr, proc.stderr
    assert elapsed < 20  # the 1 s wait, a session's start and Python's: bounded, not hung
    proc = cli(*command, "--connect", ep.split("/", 1)[1], timeout=60)
    assert proc.returncode == 2 and "write tcp/" in proc.stderr and "Traceback" not in proc.stderr


def test_replay_sends_what_the_service_reads(tmp_path):
    """A service that reads xyzw, mm and ms: replay converts the SI recording into them, and the estimates match the file's."""
    port = free_port()
    env = {"POSEDOT_INSTANCE": f"units{port}", "POSEDOT_INPUT__QUAT_ORDER": "xyzw", "POSEDOT_INPUT__POSITION_UNIT": "mm",
           "POSEDOT_INPUT__TIME_UNIT": "ms", "POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    server = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), server)
    service.start()
    client = zenoh.open(config(connect=endpoint(port)))
    try:
        settle(client)
        out = Collector(client, "posedot/broad/state")
        settle(client)
        proc = cli("replay", DATA / "broad_07_excerpt.csv", "--body", "broad", "--speed", "0", "--connect", endpoint(port))
        assert proc.returncode == 0, proc.stderr
        tab = read_pose_csv(DATA / "broad_07_excerpt.csv")
        wait_for(lambda: len(out.messages("broad")) == len(tab.t), timeout=60, what="every estimate")
        msgs = out.messages("broad")
        q = np.where(tab.present[:, None], tab.q, [1.0, 0, 0, 0])
        ref = posedot.estimate(tab.t, np.nan_to_num(tab.p), q, window=0.1, mode="causal", valid=tab.present)
        got = np.array([m["omega"] for m in msgs], float)
        np.testing.assert_allclose(np.array([m["t"] for m in msgs]), tab.t, rtol=1e-12)  # back in seconds
        assert np.nanmax(np.abs(got - ref.omega)) <= 1e-6 * np.nanmax(np.abs(ref.omega))  # ms and mm round trips: 1e-16 relative
        assert np.nanmax(np.abs(np.array([m["p"] for m in msgs], float) - tab.p)) < 1e-9
    finally:
        client.close()
        service.stop()
        server.close()


def test_status_is_a_healthcheck(live):
    service, client, ep = live
    proc = cli("status", "--connect", ep)
    assert proc.returncode == 0 and proc.stdout.startswith(f"{service.settings.instance}: ok"), proc.stderr
    proc = cli("status", "--connect", ep, "--instance", service.settings.instance, "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["health"] == "ok"
    proc = cli("status", "--connect", ep, "--instance", "nobody")
    assert proc.returncode == 1 and "no @status reply from instance 'nobody'" in proc.stderr
