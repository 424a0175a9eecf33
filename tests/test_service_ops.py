"""Running the service as a lab would: the serve command, settings, signals, a router network."""

import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh

from posedot_service import Service, load_settings
from posedot_service.config import SettingsError
from posedot_service.timerange import parse_range, parse_time
from zenoh_helpers import Collector, config, endpoint, free_port, get, wait_for

MP = zenoh.Encoding("application/msgpack")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _poses(n, t0=1_700_000_000.0):
    t = t0 + np.arange(n) / 100.0
    p = np.stack([np.sin(t - t0), np.cos(t - t0), 0.1 * (t - t0)], axis=1)
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    return t, p, q


def test_serve_command_runs_and_stops_cleanly_on_sigterm(tmp_path):
    port = free_port()
    cfg = tmp_path / "posedot.toml"
    cfg.write_text('instance = "proc1"\n[estimator]\nmodes = ["causal"]\nwindow = 0.05\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "posedot", "serve", "--config", str(cfg), "--listen", endpoint(port)],
        stderr=subprocess.PIPE,
        text=True,
    )
    client = zenoh.open(config(connect=endpoint(port)))
    try:
        wait_for(lambda: [r for r in client.liveliness().get("posedot/@alive/proc1") if r.ok], timeout=30, what="the service's liveliness token")
        out = Collector(client, "posedot/*/state")
        time.sleep(0.3)
        t, p, q = _poses(50)
        client.put("mocap/cli/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
        wait_for(lambda: len(out.messages("cli")) == 50, what="estimates")
        assert all(m["window"] == 0.05 and m["mode"] == "causal" for m in out.messages("cli"))
        assert all(ts is not None for _, _, ts, _ in out.items)  # stamped by the session's zenoh
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert "stopped" in proc.stderr.read()
        time.sleep(0.3)
        assert not [r for r in client.liveliness().get("posedot/@alive/proc1") if r.ok]
    finally:
        if proc.poll() is None:
            proc.kill()
        client.close()


@pytest.mark.parametrize(
    "env, message",
    [
        ({"POSEDOT_ESTIMATOR__WINDOW": "-1"}, "setting estimator.window: Input should be greater than 0"),
        ({"POSEDOT_INPUT__KEY": "mocap/pose"}, "setting input.key: Value error, must hold {body} exactly once"),
        ({"POSEDOT_ESTIMATOR__MODES": '["sideways"]'}, "setting estimator.modes.0"),
        ({"POSEDOT_HISTORY__MAX_BODYS": "3"}, "setting history.max_bodys: Extra inputs are not permitted"),
    ],
)
def test_bad_settings_stop_startup_with_their_name(env, message):
    proc = subprocess.run(
        [sys.executable, "-m", "posedot", "serve", "--listen", endpoint(free_port())],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **env},
    )
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_settings_file_and_environment(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text('[estimator]\nwindow = 0.2\n[imu.drone]\nlever_arm = [0.1, 0, 0]\n')
    s = load_settings(cfg, env={"POSEDOT_ESTIMATOR__MODES": '["causal","centered"]', "POSEDOT_QUEUE__SIZE": "10"})
    assert s.estimator.window == 0.2 and s.estimator.modes == ["causal", "centered"] and s.queue.size == 10
    assert s.imu["drone"].lever_arm == (0.1, 0.0, 0.0)
    cfg.write_text("[estimator\nwindow=1")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(cfg, env={})
    with pytest.raises(SettingsError, match="No such file"):
        load_settings(tmp_path / "missing.toml", env={})
    # the example file documents exactly the defaults
    example = load_settings(os.path.join(ROOT, "config", "posedot.toml"), env={}).model_dump()
    default = load_settings(env={}).model_dump()
    example.pop("instance"), default.pop("instance")
    assert example == default


def test_example_zenoh_configs_parse():
    for name in ("zenoh-peer.json5", "zenoh-client.json5", "zenoh-tls-auth.json5"):
        zenoh.Config.from_file(os.path.join(ROOT, "config", name))


def test_time_ranges():
    r = parse_range("[1.5..2.5]")
    assert r.contains(1.5) and r.contains(2.5) and not r.contains(2.6)
    r = parse_range("]1.5..2.5[")
    assert not r.contains(1.5) and not r.contains(2.5) and r.contains(2.0)
    r = parse_range("[now(-10s)..]", now=100.0)
    assert r.start == 90.0 and r.end == float("inf")
    r = parse_range("[10;500ms]")
    assert (r.start, r.end) == (10.0, 10.5)
    assert parse_time("2023-11-14T22:13:20Z") == 1_700_000_000.0
    assert parse_time("now(+1h)", now=0.0) == 3600.0
    for bad in ("1..2", "[a..b]", "[1;x]", "[1,2]"):
        with pytest.raises(ValueError):
            parse_range(bad)


def test_two_instances_behind_a_router_split_bodies_and_answer_one_wildcard_query():
    rport = free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    sessions, services = [], []
    try:
        for name, bodies in (("left", '["a1", "a2"]'), ("right", '["b1"]')):
            s = load_settings(env={"POSEDOT_INSTANCE": name, "POSEDOT_INPUT__BODIES": bodies, "POSEDOT_ESTIMATOR__MODES": '["causal"]'})
            z = zenoh.open(config(connect=endpoint(rport), mode="client"))
            svc = Service(s, z)
            svc.start()
            sessions.append(z)
            services.append(svc)
        pub = zenoh.open(config(connect=endpoint(rport), mode="client"))
        querier = zenoh.open(config(connect=endpoint(rport), mode="client"))
        sessions += [pub, querier]
        out = Collector(querier, "posedot/*/state")
        time.sleep(0.5)
        t, p, q = _poses(30)
        for body in ("a1", "a2", "b1"):
            pub.put(f"mocap/{body}/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
        wait_for(lambda: all(len(out.messages(b)) == 30 for b in ("a1", "a2", "b1")), what="estimates from both instances")
        ok, err = get(querier, "posedot/*/state")
        assert not err and sorted(k for k, _ in ok) == ["posedot/a1/state", "posedot/a2/state", "posedot/b1/state"]
        alive = sorted(str(r.ok.key_expr) for r in querier.liveliness().get("posedot/@alive/*") if r.ok)
        assert alive == ["posedot/@alive/left", "posedot/@alive/right"]
        statuses = get(querier, "posedot/@status")[0]
        assert sorted(sorted(m["bodies"]) for _, m in statuses) == [["a1", "a2"], ["b1"]]
    finally:
        for svc in services:
            svc.stop()
        for z in sessions:
            z.close()
        router.close()
