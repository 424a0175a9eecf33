"""posedot replay and posedot query against a live service, on a real recording."""

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

import posedot
from posedot.compare import compare_gyro, interior
from posedot.recordings import read_pose_csv
from posedot_service import Service, load_settings

from zenoh_helpers import Collector, config, endpoint, free_port, settle, wait_for

DATA = Path(__file__).parent / "data"


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "posedot", *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def live():
    port = free_port()
    env = {"POSEDOT_INSTANCE": f"tools{port}", "POSEDOT_IMU__BROAD__LEVER_ARM": "[0, 0, 0]", "POSEDOT_HISTORY__QUERY_CAP": "100000",
           # these tests count every live state of a full-speed replay: block, not drop, on a loaded machine
           "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    server = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), server)
    service.start()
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
    line = [ln for ln in cli("compare", DATA / "broad_15_excerpt.csv", "--window", "0.1").stdout.splitlines() if ln.strip().startswith("0.1 ")][0]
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
    rate, speed, spin, latency = (float(v) for v in rows[0].split()[2:6])
    assert rate > 0 and speed > 0 and spin > 0 and latency >= 0  # a rate's size is a benchmark's business
    assert "latency ms" in last[1] and "rejected" in last[1]
