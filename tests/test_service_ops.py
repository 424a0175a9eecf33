"""Running the service as a lab would: the serve command, settings, signals, a router network."""

import json
import os
import signal
import subprocess
import sys

import msgpack
import numpy as np
import pytest
import zenoh

import posedot
from posedot_service import Service, load_settings
from posedot_service.config import SettingsError
from posedot_service.timerange import parse_range, parse_time

from zenoh_helpers import Collector, config, endpoint, free_port, get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _poses(n, t0=1_700_000_000.0):
    t = t0 + np.arange(n) / 100.0
    p = np.stack([np.sin(t - t0), np.cos(t - t0), 0.1 * (t - t0)], axis=1)
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    return t, p, q


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_serve_command_drains_and_flushes_centred_estimates_on_a_signal(tmp_path, sig):
    port = free_port()
    cfg = tmp_path / "posedot.toml"
    cfg.write_text('instance = "proc1"\n[estimator]\nmodes = ["causal", "centered"]\nwindow = 0.05\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "posedot", "serve", "--config", str(cfg), "--listen", endpoint(port)],
        stderr=subprocess.PIPE,
        text=True,
    )
    client = zenoh.open(config(connect=endpoint(port)))
    alive = lambda: [r for r in client.liveliness().get("posedot/@alive/proc1") if r.ok]  # noqa: E731
    try:
        wait_for(alive, timeout=30, what="the service's liveliness token")
        healthy = lambda: any(json.loads(r.ok.payload.to_string())["health"] == "ok"  # noqa: E731
                              for r in client.get("posedot/@status", timeout=2.0) if r.ok)
        wait_for(healthy, timeout=300, what="the kernels compiled (cold when the caches are)")
        out = Collector(client, "posedot/*/state")
        settle(client)
        t, p, q = _poses(50)
        client.put("mocap/cli/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
        wait_for(lambda: len(out.messages("cli", "causal")) == 50, what="causal estimates")
        assert all(m["window"] == 0.05 for m in out.messages("cli"))
        assert all(ts is not None for _, _, ts, _ in out.items)  # stamped by the session's zenoh
        pending = 50 - len(out.messages("cli", "centered"))
        assert pending >= 2  # the last 25 ms of poses: their centred windows are still open
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == 0
        assert "stopped" in proc.stderr.read()
        # the pending centred estimates were flushed before the session closed
        wait_for(lambda: len(out.messages("cli", "centered")) == 50, what="the flushed centred estimates")
        assert [m["t"] for m in out.messages("cli", "centered")] == t.tolist()
        wait_for(lambda: not alive(), what="the liveliness token withdrawn")
    finally:
        if proc.poll() is None:
            proc.kill()
        client.close()


@pytest.mark.parametrize(
    "env, message",
    [
        ({"POSEDOT_ESTIMATOR__WINDOW": "-1"}, "POSEDOT_ESTIMATOR__WINDOW='-1': Input should be greater than 0"),
        ({"POSEDOT_INPUT__KEY": "mocap/pose"}, "POSEDOT_INPUT__KEY='mocap/pose': Value error, must hold {body} exactly once"),
        ({"POSEDOT_ESTIMATOR__MODES": '["sideways"]'}, "setting estimator.modes.0"),
        ({"POSEDOT_ESTIMATOR__MODES": "causal"}, "POSEDOT_ESTIMATOR__MODES: not valid JSON"),
        ({"POSEDOT_HISTORY__MAX_BODYS": "3"}, "POSEDOT_HISTORY__MAX_BODYS: no such setting"),
        ({"POSEDOT_LISTEN": "x"}, "POSEDOT_LISTEN: no such setting"),
        ({"POSEDOT_ESTIMATOR__MAX_LAG": "0.3"}, 'max_lag applies to method = "smoother"'),
        ({"POSEDOT_ESTIMATOR__METHOD": "smoother", "POSEDOT_ESTIMATOR__LAG": "0.1", "POSEDOT_ESTIMATOR__MAX_LAG": "0.05"},
         "max_lag must be a number of seconds >= lag (0.1)"),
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


def test_environment_values_are_text_unless_lists_and_levels_any_case(tmp_path):
    s = load_settings(env={"POSEDOT_INSTANCE": "42", "POSEDOT_LOG_LEVEL": "debug", "POSEDOT_INPUT__BODIES": '["7", "b"]'})
    assert s.instance == "42" and s.log_level == "DEBUG" and s.input.bodies == ["7", "b"]
    cfg = tmp_path / "s.toml"
    cfg.write_text('log_level = "warning"\n[estimator]\nwindow = 0.2\n')
    s = load_settings(cfg, env={"POSEDOT_ESTIMATOR__WINDOW": "0.05"})  # the environment over the file
    assert s.estimator.window == 0.05 and s.log_level == "WARNING"
    cfg.write_text("[estimator]\nwindow = -0.2\n")
    with pytest.raises(SettingsError, match="setting estimator.window: Input should be greater than 0 \\(got -0.2\\)"):
        load_settings(cfg, env={})  # from the file: named by its key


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


def test_example_zenoh_configs_parse_into_what_their_comments_say():
    import json

    modes = {}
    for name in ("zenoh-peer.json5", "zenoh-client.json5", "zenoh-tls-auth.json5"):
        c = zenoh.Config.from_file(os.path.join(ROOT, "config", name))
        modes[name] = json.loads(c.get_json("mode"))
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False, name
        assert json.loads(c.get_json("timestamping/enabled")) is True, name  # posedot's latency measure needs it
    assert modes == {"zenoh-peer.json5": "peer", "zenoh-client.json5": "client", "zenoh-tls-auth.json5": "client"}
    tls = zenoh.Config.from_file(os.path.join(ROOT, "config", "zenoh-tls-auth.json5"))
    assert json.loads(tls.get_json("connect/endpoints"))[0].startswith("tls/")
    assert json.loads(tls.get_json("transport/auth/usrpwd/user")) == "posedot"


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
    for bad in ("1..2", "[a..b]", "[1;x]", "[1,2]", "[nan..]", "[..NaN]", "[nan;1s]"):  # a NaN bound selected nothing, silently
        with pytest.raises(ValueError):
            parse_range(bad)


def test_two_instances_behind_a_router_split_bodies_and_answer_one_wildcard_query():
    rport = free_port()
    router = zenoh.open(config(listen=endpoint(rport), mode="router"))
    sessions, services = [], []
    try:
        for name, bodies in (("left", '["a1", "a2"]'), ("right", '["b1"]')):
            s = load_settings(env={"POSEDOT_INSTANCE": name, "POSEDOT_INPUT__BODIES": bodies, "POSEDOT_ESTIMATOR__MODES": '["causal"]'})
            z = zenoh.open(config(connect=endpoint(rport), mode="client", service=True))
            svc = Service(s, z)
            svc.start()
            sessions.append(z)
            services.append(svc)
        pub = zenoh.open(config(connect=endpoint(rport), mode="client"))
        querier = zenoh.open(config(connect=endpoint(rport), mode="client"))
        sessions += [pub, querier]
        out = Collector(querier, "posedot/*/state")
        # both instances reachable through the router, and past the subscriber's declaration
        wait_for(lambda: len(get(querier, "posedot/@status")[0]) == 2, what="both instances' @status")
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


def test_a_cold_start_answers_status_at_once_and_estimates_what_arrives_while_warming(tmp_path):
    """An empty numba cache (a fresh install, a new container): @status at once, "warming" until the kernels are
    compiled, and every pose sent meanwhile estimated once they are."""
    import time

    listen = free_port()
    client = zenoh.open(config(listen=endpoint(listen)))  # the service connects to us: no reconnect back-off in the timing
    out = Collector(client, "posedot/cold/state")
    start = time.monotonic()
    proc = _cold_serve(tmp_path, "cold", listen, stderr=subprocess.DEVNULL)
    try:
        def health():
            return (st := _status(client)) and st["health"]

        first = wait_for(health, timeout=30, what="a first @status")
        # answered before the kernels compiled (minutes cold); the bound is loose for a loaded machine's imports
        assert time.monotonic() - start < 10.0 and first == "warming"
        t, p, q = _poses(100)
        for i in range(len(t)):  # while the kernels compile
            client.put("mocap/cold/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP,
                       congestion_control=zenoh.CongestionControl.BLOCK)
        assert health() == "warming"
        wait_for(lambda: health() == "ok", timeout=300, what="the kernels compiled")
        wait_for(lambda: len(out.messages("cold")) == len(t), timeout=30, what="every pose estimated")
        ref = posedot.estimate(t, p, q, mode="causal")
        assert [m["t"] for m in out.messages("cold")] == t.tolist()
        np.testing.assert_allclose([m["v"] for m in out.messages("cold")], ref.v, rtol=0, atol=1e-9)
    finally:
        stop_or_kill(proc)
        client.close()


def test_a_stop_while_warming_exits_at_once_and_says_what_it_did_not_estimate(tmp_path):
    """SIGTERM while the kernels compile (a container stopped early): exit 0 within seconds, not after the compile."""
    import signal

    listen = free_port()
    client = zenoh.open(config(listen=endpoint(listen)))
    proc = _cold_serve(tmp_path, "early", listen, stderr=subprocess.PIPE)
    try:
        def status():
            return _status(client)

        assert wait_for(status, timeout=30, what="a first @status")["health"] == "warming"
        t, p, q = _poses(10)
        for i in range(len(t)):
            client.put("mocap/early/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP,
                       congestion_control=zenoh.CongestionControl.BLOCK)
        queued = wait_for(lambda: (st := status()) and st["queue"]["depth"] == len(t) and st, timeout=10, what="the poses queued")
        assert queued["health"] == "warming"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)  # a cold compile takes minutes
        assert proc.returncode == 0, err
        assert f"stopped while warming up: {len(t)} queued samples not estimated" in err, err
    finally:
        stop_or_kill(proc)
        client.close()


def _cold_serve(tmp_path, instance: str, connect_port: int, stderr) -> subprocess.Popen:
    """`posedot serve` on an empty numba cache (as a fresh install), causal only, no durable history, connecting to us."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "POSEDOT_INSTANCE": instance, "POSEDOT_ESTIMATOR__MODES": '["causal"]',
           "POSEDOT_HISTORY__DIR": ""}
    return subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", endpoint(free_port()), "--connect", endpoint(connect_port)],
                            env=env, stderr=stderr, text=True)


def _status(client) -> dict | None:
    """The first @status reply, decoded, or None (within 0.2 s)."""
    replies = [json.loads(r.ok.payload.to_string()) for r in client.get("posedot/@status", timeout=0.2) if r.ok]
    return replies[0] if replies else None


def stop_or_kill(proc: subprocess.Popen) -> None:
    """Terminates a service; one that will not stop is killed, or it would load every later test."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def test_a_client_of_a_router_waits_for_it_instead_of_exiting():
    """config/zenoh-client.json5, started before its router (as compose may): it waits, then serves."""
    import time

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--zenoh-config", os.path.join(ROOT, "config", "zenoh-client.json5"),
                             "--connect", endpoint(port)], env={**os.environ, "POSEDOT_INSTANCE": "waits"}, stderr=subprocess.PIPE, text=True)
    router = client = None
    try:
        time.sleep(3.0)  # no router yet: a deliberate wait, to see that it does not exit
        assert proc.poll() is None, proc.stderr.read()
        router = zenoh.open(config(listen=endpoint(port), mode="router"))
        client = zenoh.open(config(connect=endpoint(port), mode="client"))
        settle(client, timeout=30)  # its @status answers through the router
    finally:
        stop_or_kill(proc)
        for s in (client, router):
            if s is not None:
                s.close()


def test_an_imu_from_the_environment_keeps_its_body_name_as_written():
    s = load_settings(env={"POSEDOT_IMU__Drone1__LEVER_ARM": "[0.1, 0, 0]", "POSEDOT_IMU__drone2__GRAVITY": "9.8"})
    assert s.imu["Drone1"].lever_arm == (0.1, 0.0, 0.0) and s.imu["drone2"].gravity == 9.8 and set(s.imu) == {"Drone1", "drone2"}
