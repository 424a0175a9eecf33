"""The zenoh service end to end, on real sessions over loopback."""

import json
import math
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth
from posedot_service import Service, load_settings, wire

from helpers import noisy
from zenoh_helpers import Collector, config, endpoint, free_port, get, settle, wait_for

MP = zenoh.Encoding("application/msgpack")
JS = zenoh.Encoding.APPLICATION_JSON
FIELDS = ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")


@pytest.fixture
def lab(tmp_path):
    """A running service (peer, listening on a free port) and a client session connected to it."""
    made = []

    def make(env=None, **settings_env):
        # tests that count every live state run with congestion "block" (nothing dropped on a loaded
        # machine); the tests of "drop", the default, say so
        env = {"OUTPUT__CONGESTION_CONTROL": "block", **(env or {})}
        env = {"POSEDOT_" + (k if k.startswith("IMU__") else k.upper()): v for k, v in env.items()}  # a body name keeps its case
        port = free_port()
        settings = load_settings(env={"POSEDOT_INSTANCE": f"test{port}", **env})
        srv_session = zenoh.open(config(listen=endpoint(port), service=True))  # as `posedot serve` opens it
        service = Service(settings, srv_session, stamped_by_zenoh=True)
        service.test_endpoint = endpoint(port)  # for the tests' other sessions
        service.start()
        client = zenoh.open(config(connect=endpoint(port)))
        settle(client)
        # the kernels compiled: a test's poses wait in the queue until then, longer than its own waits on a cold cache
        wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")
        made.append((service, srv_session, client))
        return service, client

    yield make
    for service, srv_session, client in made:
        if service._running.is_set():
            service.stop()
        client.close()
        srv_session.close()


def _poses(n=300, rate=200.0, seed=0):
    t = 1_700_000_000.0 + jittered_times(n, rate, seed=seed)
    tr = truth(t - t[0])
    p, q = noisy(tr, 3e-4, 0.1, seed=seed, flip=0.2)
    return t, p, q


def _check_against_batch(msgs, t, p, q, window, mode):
    """Every field of every state against posedot.estimate on the same poses."""
    tkey = "t_ns" if t.dtype.kind == "i" else "t"
    assert [m[tkey] for m in msgs] == t.tolist()  # every pose, once, in order, t as carried (exact)
    assert all(type(m[tkey]) is (int if tkey == "t_ns" else float) for m in msgs)
    ref = posedot.estimate(t, p, q, window=window, mode=mode)
    assert [m["valid"] for m in msgs] == ref.valid.tolist()
    assert [m["n"] for m in msgs] == ref.n.tolist()
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))  # per body and mode, no gap
    assert all(m["window"] == window and m["mode"] == mode for m in msgs)
    np.testing.assert_array_equal(np.array([m["p"] for m in msgs]), p)  # positions pass through untouched
    got_q = np.array([m["q"] for m in msgs])  # unit, and sign-continuous: q up to sign, to rounding
    np.testing.assert_allclose(got_q * np.sign(np.sum(got_q * q, axis=1))[:, None], q / np.linalg.norm(q, axis=1)[:, None], rtol=0, atol=1e-12)
    for k in FIELDS:
        got = np.array([m[k] for m in msgs], dtype=float)
        want = getattr(ref, k)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=k)
        scale = np.nanmax(np.abs(want))
        assert np.nanmax(np.abs(got - want)) <= 1e-9 * scale, k


def test_estimates_over_zenoh_equal_core_batch(lab):
    service, client = lab({"ESTIMATOR__MODES": '["centered", "causal"]', "ESTIMATOR__WINDOW": "0.05"})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses()
    t2, p2, q2 = _poses(seed=1)
    pub_a = client.declare_publisher("mocap/drone1/pose", encoding=MP)
    for i in range(len(t)):
        pub_a.put(msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}))
        client.put("mocap/drone2/pose", json.dumps({"t": float(t2[i]), "p": p2[i].tolist(), "q": q2[i].tolist()}), encoding=JS)
    wait_for(lambda: len(out.messages("drone1", "causal")) == len(t) and len(out.messages("drone2", "causal")) == len(t), what="causal estimates")
    service.stop()  # drains and emits the pending centred estimates
    wait_for(lambda: len(out.messages("drone2", "centered")) == len(t), what="centred estimates")
    for body, (tt, pp, qq) in (("drone1", (t, p, q)), ("drone2", (t2, p2, q2))):
        for mode in ("centered", "causal"):
            _check_against_batch(out.messages(body, mode), tt, pp, qq, 0.05, mode)
    key, msg, ts, enc = out.items[0]
    assert key.startswith("posedot/drone") and key.endswith("/state") and enc == "application/msgpack" and ts is not None
    assert wire.StateMessage.model_validate(msg).window == 0.05


def test_batches_frames_ns_and_xyzw(lab):
    service, client = lab({"INPUT__QUAT_ORDER": "xyzw", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=200)
    t_ns = (np.round((t - 1_700_000_000.0) * 1e9)).astype(np.int64) + 1_700_000_000 * 10**9
    xyzw = q[:, [1, 2, 3, 0]]
    for a in range(0, 200, 50):  # batch messages, column by column, with int ns times
        client.put("mocap/batched/pose", msgpack.packb({"t_ns": t_ns[a : a + 50].tolist(), "p": p[a : a + 50].tolist(), "q": xyzw[a : a + 50].tolist()}), encoding=MP)
    for i in range(200):  # frames of two bodies
        bodies = {"f1": {"p": p[i].tolist(), "q": xyzw[i].tolist()}, "f2": {"p": (p[i] + 1).tolist(), "q": xyzw[i].tolist()}}
        client.put("mocap/frame", msgpack.packb({"t": float(t[i]), "bodies": bodies}), encoding=MP)
    wait_for(lambda: all(len(out.messages(b)) == 200 for b in ("batched", "f1", "f2")), what="estimates")
    _check_against_batch(out.messages("batched"), t_ns, p, q, 0.1, "causal")
    _check_against_batch(out.messages("f1"), t, p, q, 0.1, "causal")
    _check_against_batch(out.messages("f2"), t, p + 1, q, 0.1, "causal")


def test_input_units_mm_and_ms_on_every_path(lab):
    """[input] position_unit = mm, time_unit = ms: per-pose msgpack, JSON and frames, estimated as the SI poses."""
    service, client = lab({"INPUT__POSITION_UNIT": "mm", "INPUT__TIME_UNIT": "ms", "INPUT__QUAT_ORDER": "xyzw", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=200)
    t_ms, p_mm, xyzw = (t - 1_700_000_000.0) * 1e3, p * 1e3, q[:, [1, 2, 3, 0]]
    for i in range(len(t)):
        pose = {"t": float(t_ms[i]), "p": p_mm[i].tolist(), "q": xyzw[i].tolist()}
        client.put("mocap/fast/pose", msgpack.packb(pose), encoding=MP)
        client.put("mocap/generic/pose", json.dumps(pose), encoding=JS)
        client.put("mocap/frame", msgpack.packb({"t": float(t_ms[i]), "bodies": {"framed": {"p": pose["p"], "q": pose["q"]}}}), encoding=MP)
    wait_for(lambda: all(len(out.messages(b)) == len(t) for b in ("fast", "generic", "framed")), what="estimates")
    for body in ("fast", "generic", "framed"):  # states carry t in seconds and p in metres
        _check_against_batch(out.messages(body), t_ms * 1e-3, p_mm * 1e-3, q, 0.1, "causal")
    (_, status), = get(client, "posedot/@status")[0]
    assert {k: status["config"][k] for k in ("quat_order", "position_unit", "time_unit")} == {"quat_order": "xyzw", "position_unit": "mm",
                                                                                             "time_unit": "ms"}


def test_bad_input_is_counted_and_loses_no_valid_sample(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=200)
    bad = [
        (b"\xc1\xc1garbage", MP),
        (b"{not json", JS),
        (msgpack.packb([1, 2, 3]), MP),
        (msgpack.packb({"p": [0, 0, 0], "q": [1, 0, 0, 0]}), MP),  # no time
        (msgpack.packb({"t": "noon", "p": [0, 0, 0], "q": [1, 0, 0, 0]}), MP),
        (msgpack.packb({"t": 1.7e9 + 5, "p": [0, 0], "q": [1, 0, 0, 0]}), MP),
        (msgpack.packb({"t": 1.7e9 + 5, "p": [0, 0, 0], "q": [0, 0, 0, 0]}), MP),
        (msgpack.packb({"t": 1.7e9 + 5, "p": [0, float("nan"), 0], "q": [1, 0, 0, 0]}), MP),
    ]
    sent_bad = 0
    for i in range(len(t)):
        if i % 10 == 5:
            payload, enc = bad[(i // 10) % len(bad)]
            client.put("mocap/robot/pose", payload, encoding=enc)
            sent_bad += 1
        if i % 25 == 7:  # an old timestamp: rejected as non-increasing
            client.put("mocap/robot/pose", msgpack.packb({"t": float(t[i - 3]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
            sent_bad += 1
        client.put("mocap/robot/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("robot")) == len(t), what="every valid sample's estimate")
    _check_against_batch(out.messages("robot"), t, p, q, 0.1, "causal")
    (key, status), = get(client, "posedot/@status")[0]
    robot = status["bodies"]["robot"]
    assert sum(robot["rejected"].values()) == sent_bad
    assert {"undecodable", "missing_field", "time_type", "shape", "zero_quaternion", "nonfinite_position", "non_increasing_time"} <= set(robot["rejected"])
    assert robot["published"] == len(t) and status["queue"]["dropped"] == 0


def test_queries_latest_range_limit_cap_and_reestimate(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal", "centered"]', "HISTORY__QUERY_CAP": "150"})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=300)
    for body, shift in (("a", 0.0), ("b", 1.0)):
        client.put(f"mocap/{body}/pose", msgpack.packb({"t": t.tolist(), "p": (p + shift).tolist(), "q": q.tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("b", "causal")) == 300 and len(out.messages("b", "centered")) >= 280, what="estimates")

    ok, err = get(client, "posedot/a/state")
    assert not err and len(ok) == 1 and ok[0][1]["t"] == t[-1] and ok[0][1]["mode"] == "causal"
    ok, _ = get(client, "posedot/a/state?mode=centered")
    assert ok[0][1]["mode"] == "centered" and ok[0][1]["t"] < t[-1]
    ok, _ = get(client, "posedot/*/state")  # wildcard: every body
    assert sorted(k for k, _ in ok) == ["posedot/a/state", "posedot/b/state"]

    lo, hi = float(t[100]), float(t[199])
    ok, err = get(client, f"posedot/a/state?_time=[{lo!r}..{hi!r}]")
    assert not err and [m["t"] for _, m in ok] == t[100:200].tolist()
    assert [m["seq"] for _, m in ok] == list(range(100, 200))  # the live stream's seq, kept in the history
    ok, err = get(client, f"posedot/a/state?_time=]{lo!r}..{hi!r}[")
    assert [m["t"] for _, m in ok] == t[101:199].tolist()
    ok, err = get(client, "posedot/a/state?_time=[..]")  # 300 > cap of 150
    assert not ok and "cap of 150" in err[0]
    ok, err = get(client, "posedot/a/state?_time=[..];limit=20")
    assert not err and [m["t"] for _, m in ok] == t[:20].tolist()
    ok, err = get(client, "posedot/a/state?_time=[..];limit=151")
    assert not ok and "over the server's cap" in err[0]
    ok, err = get(client, "posedot/a/state?_time=[now(-1000w)..now()]")  # Unix-epoch stream: now() applies
    assert not ok and "cap" in err[0]
    ok, err = get(client, "posedot/a/state?_time=[yesterday..]")
    assert not ok and "not a time" in err[0]

    # re-estimate a past range with another window and mode, from the retained raw poses
    ok, err = get(client, f"posedot/a/estimate?_time=[{lo!r}..{hi!r}];window=0.05;mode=centered")
    assert not err and len(ok) == 100
    ref = posedot.estimate(t, p, q, window=0.05, mode="centered")
    got = np.array([m["omega"] for _, m in ok])
    assert np.abs(got - ref.omega[100:200]).max() <= 1e-9 * np.abs(ref.omega).max()
    assert all(m["window"] == 0.05 and "seq" not in m for _, m in ok)  # not the live stream: no seq
    ok, err = get(client, f"posedot/a/estimate?t={float(t[150]) + 1e-4!r};window=0.2")
    assert len(ok) == 1 and ok[0][1]["t"] == t[150]
    ok, err = get(client, "posedot/a/estimate?window=-1")
    assert not ok and "window" in err[0]

    ok, err = get(client, f"posedot/b/pose?_time=[{lo!r}..{hi!r}]")
    assert len(ok) == 100 and np.allclose([m["p"] for _, m in ok], p[100:200] + 1)

    alive = [str(r.ok.key_expr) for r in client.liveliness().get("posedot/@alive/*")]
    assert alive == [f"posedot/@alive/{service.settings.instance}"]


def test_max_bodies_and_allow_list(lab):
    service, client = lab({"HISTORY__MAX_BODIES": "2", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=20)
    for body in ("one", "two", "three", "four"):
        client.put(f"mocap/{body}/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("two")) == 20, what="estimates")
    wait_for(lambda: service.status()["counters"]["rejected_body_samples"] == 40, what="the refused bodies' samples counted")
    settle(client)  # anything put for them would have arrived before this round trip's reply
    assert not out.messages("three") and not out.messages("four")
    (_, status), = get(client, "posedot/@status")[0]
    assert set(status["bodies"]) == {"one", "two"} and status["counters"]["rejected_body_samples"] == 40


@pytest.mark.parametrize("ns", [False, True])
def test_dropouts_split_the_stream_and_the_reestimates(lab, ns):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=100)
    if ns:
        t = np.round(t * 1e9).astype(np.int64)
    key = "t_ns" if ns else "t"
    valid = np.ones(100, dtype=bool)
    valid[40] = False
    for i in range(100):
        ti = t[i].item()
        msg = {key: ti, "p": p[i].tolist(), "q": q[i].tolist()} if valid[i] else {key: ti, "valid": False}
        client.put("mocap/x/pose", msgpack.packb(msg), encoding=MP)
    wait_for(lambda: len(out.messages("x")) == 99, what="estimates")
    ref = posedot.estimate(t, p, q, window=0.1, mode="causal", valid=valid)
    got = out.messages("x")
    assert [m[key] for m in got] == t[valid].tolist()
    assert [m["n"] for m in got] == ref.n[valid].tolist()
    # re-estimation from the retained poses splits at the dropout too
    ok, err = get(client, "posedot/x/estimate?mode=causal")
    assert not err and [m[key] for _, m in ok] == t[valid].tolist()
    assert [m["n"] for _, m in ok] == ref.n[valid].tolist()
    ok, err = get(client, "posedot/x/pose")
    assert [m["valid"] for _, m in ok] == valid.tolist()


def test_full_queue_drops_and_counts_then_recovers(lab):
    # a queue of 5 and a stalled worker: the burst overflows, is counted, and the service goes on
    service, client = lab({"QUEUE__SIZE": "5", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=60)
    with service.lock:  # the worker blocks on the lock as soon as it has a batch
        for i in range(50):
            client.put("mocap/burst/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
        time.sleep(1.0)  # a stall of the worker, not a wait on a result: the rest lands in zenoh's channel meanwhile
    dropped = wait_for(lambda: get(client, "posedot/@status")[0][0][1]["queue"]["dropped"], what="counted drops")
    assert 0 < dropped < 50
    wait_for(lambda: len(out.messages("burst")) == 50 - dropped, what="what the queue held")
    for i in range(50, 60):  # one at a time, each estimated before the next: nothing more is dropped
        client.put("mocap/burst/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
        wait_for(lambda i=i: len(out.messages("burst")) == i + 1 - dropped, what=f"the estimate of pose {i}")
    wait_for(lambda: len(out.messages("burst")) == 60 - dropped, what=f"estimates after the burst (dropped {dropped})")
    (_, status), = get(client, "posedot/@status")[0]
    assert status["queue"]["dropped"] == dropped and status["bodies"]["burst"]["published"] == 60 - dropped


def test_block_policy_pushes_back_instead_of_dropping(lab):
    service, client = lab({"QUEUE__SIZE": "5", "QUEUE__POLICY": "block", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=200)
    for i in range(200):
        client.put("mocap/steady/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("steady")) == 200, what="every estimate")
    (_, status), = get(client, "posedot/@status")[0]
    assert status["queue"]["dropped"] == 0
    assert status["processing_latency_ms"]["samples"] == 200
    stages = status["worker_us_per_pose"]  # where the worker's time went, per pose decoded
    assert stages["poses"] == 200
    assert set(stages) == {"take", "decode", "estimate", "publish", "keep", "cycle", "poses"}
    assert all(stages[k] > 0 for k in ("decode", "estimate", "publish", "keep"))


def test_status_latency_since_counts_only_later_arrivals(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=120)

    def put(rows):
        for i in rows:
            client.put("mocap/late/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)

    put(range(50))
    wait_for(lambda: len(out.messages("late")) == 50, what="the first estimates")
    between = time.time()  # every sample so far has arrived and been estimated
    wait_for(lambda: time.time() > between + 0.01, what="the clock past `between`")  # later arrivals stamped after it
    put(range(50, 120))
    wait_for(lambda: len(out.messages("late")) == 120, what="every estimate")
    (_, every), = get(client, "posedot/@status")[0]
    (_, later), = get(client, f"posedot/@status?since={between!r}")[0]
    assert every["processing_latency_ms"]["samples"] == 120
    assert later["processing_latency_ms"]["samples"] == 70
    assert later["processing_latency_ms"]["first_arrival_s"] >= between
    assert later["bodies"]["late"]["received"] == 120  # since= narrows the latency only
    assert 0 <= later["bodies"]["late"]["latency_ms"] < 5000  # the body's last sample, arrival to put
    for bad in ("yesterday", "nan"):
        ok, err = get(client, f"posedot/@status?since={bad}")
        assert not ok and "since: " in err[0] and f"'{bad}' is not a" in err[0]


def test_ros2_pose_stamped_over_rmw_zenoh_keys(lab):
    from posedot_service import ros2

    service, client = lab({"ROS2__ENABLED": "true", "ROS2__DOMAIN": "3", "ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=150)
    t_ns = np.round(t * 1e9).astype(np.int64)
    for hash_chunk in ("TypeHashNotSupported",):
        key = f"3/vicon/quad7/pose/geometry_msgs::msg::dds_::PoseStamped_/{hash_chunk}"
        for i in range(150):
            client.put(key, ros2.encode_pose_stamped(int(t_ns[i]), "world", p[i], q[i]), encoding=zenoh.Encoding.APPLICATION_CDR)
    client.put("3/vicon/quad7/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_00", b"\x00\x01\x00\x00garbage")
    wait_for(lambda: len(out.messages("quad7")) == 150, what="estimates from ROS 2 poses")
    _check_against_batch(out.messages("quad7"), t_ns, p, q, 0.1, "causal")
    (_, status), = get(client, "posedot/@status")[0]
    assert status["bodies"]["quad7"]["rejected"] == {"cdr": 1}


def test_estimates_published_as_ros2_topics_on_rmw_zenoh_keys(lab):
    from rosbags.typesys import Stores, get_typestore

    from posedot_service import ros2

    ts = get_typestore(Stores.ROS2_JAZZY)
    service, client = lab({"ROS2__PUBLISH": "true", "ROS2__ENABLED": "true", "ESTIMATOR__MODES": '["causal"]', "IMU__r1__LEVER_ARM": "[0.1, 0, 0]"})
    got = {}

    def on(sample):
        got.setdefault(str(sample.key_expr), []).append((sample.payload.to_bytes(), sample.attachment.to_bytes(), str(sample.encoding)))

    sub = client.declare_subscriber("0/posedot/**", on)
    settle(client)
    t, p, q = _poses(n=60)
    client.put("mocap/r1/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
    twist_key = ros2.topic_key(0, "/posedot/r1/twist", ros2.TWIST_STAMPED)
    imu_key = ros2.topic_key(0, "/posedot/r1/imu", ros2.IMU)
    ref = posedot.estimate(t, p, q, window=0.1, mode="causal")
    wait_for(lambda: len(got.get(twist_key, [])) == int(ref.valid.sum()) and len(got.get(imu_key, [])) == int(ref.valid.sum()), what="ROS 2 messages")
    assert twist_key == "0/posedot/r1/twist/geometry_msgs::msg::dds_::TwistStamped_/" + ts.hash_rihs01(ros2.TWIST_STAMPED)
    for name in (ros2.POSE_STAMPED, ros2.TWIST_STAMPED, ros2.ACCEL_STAMPED, ros2.IMU):
        assert ros2.TYPE_HASH[name] == ts.hash_rihs01(name)
    valid = np.flatnonzero(ref.valid)
    stamps = [int(round(x * 1e9)) for x in t[valid]]
    vec = lambda v: [v.x, v.y, v.z]  # noqa: E731
    accel_key = ros2.topic_key(0, "/posedot/r1/accel", ros2.ACCEL_STAMPED)
    wait_for(lambda: len(got.get(accel_key, [])) == len(valid), what="AccelStamped messages")
    ros_accel = quat.rotate_inverse(ref.q, ref.a_world)  # Rᵀ·a_world: what ROS means by an AccelStamped
    np.testing.assert_allclose(ros_accel, ref.a + np.cross(ref.omega, ref.v), rtol=0, atol=1e-9 * np.abs(ros_accel[valid]).max())
    for key, msgtype, linear, angular in ((twist_key, ros2.TWIST_STAMPED, ref.v, ref.omega), (accel_key, ros2.ACCEL_STAMPED, ros_accel, ref.alpha)):
        msgs = [ts.deserialize_cdr(payload, msgtype) for payload, _, _ in got[key]]
        body = [m.twist if msgtype == ros2.TWIST_STAMPED else m.accel for m in msgs]
        for field, name, values in ((lambda b: b.linear, "linear", linear), (lambda b: b.angular, "angular", angular)):
            want = values[valid]
            np.testing.assert_allclose([vec(field(b)) for b in body], want, rtol=0, atol=1e-9 * np.abs(want).max(), err_msg=f"{msgtype} {name}")
        assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs] == stamps
        assert all(m.header.frame_id == "r1" for m in msgs)
        seqs = [int.from_bytes(att[:8], "little", signed=True) for _, att, _ in got[key]]
        assert seqs == list(range(1, len(valid) + 1)) and all(len(att) == 33 and att[16] == 16 for _, att, _ in got[key])
        assert all(enc == "application/cdr" for _, _, enc in got[key])
    reading = posedot.VirtualImu(lever_arm=[0.1, 0, 0]).measure(ref)
    imus = [ts.deserialize_cdr(payload, ros2.IMU) for payload, _, _ in got[imu_key]]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in imus] == stamps
    assert all(m.header.frame_id == "r1_imu" for m in imus)
    q_ros = np.array([[m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z] for m in imus])
    q_ref = ref.q[valid] / np.linalg.norm(ref.q[valid], axis=1)[:, None]
    np.testing.assert_allclose(q_ros * np.sign(np.sum(q_ros * q_ref, axis=1))[:, None], q_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose([vec(m.angular_velocity) for m in imus], reading.gyro[valid], rtol=0, atol=1e-9 * np.abs(reading.gyro[valid]).max())
    np.testing.assert_allclose([vec(m.linear_acceleration) for m in imus], reading.accel[valid], rtol=0, atol=1e-9 * np.abs(reading.accel[valid]).max())
    gyro_cov, accel_cov = posedot.VirtualImu(lever_arm=[0.1, 0, 0]).covariances(ref)
    for field, want in (("angular_velocity_covariance", gyro_cov), ("linear_acceleration_covariance", accel_cov)):
        got_cov, want = np.array([np.reshape(getattr(m, field), (3, 3)) for m in imus]), want[valid]
        known = np.isfinite(want).all(axis=(1, 2))  # σ is not known from the fewest samples (n = 3): sent as unknown, 0
        assert known.sum() > len(known) - 3 and not got_cov[~known].any()
        np.testing.assert_allclose(got_cov[known], want[known], rtol=1e-6, atol=1e-6 * np.abs(want[known]).max())  # streaming vs batch σ
        assert (got_cov[known][:, [0, 1, 2], [0, 1, 2]] > 0).all()
    assert all(not any(m.orientation_covariance) for m in imus)  # no [ros2] orientation_stddev: unknown
    odom_key = ros2.topic_key(0, "/posedot/r1/odom", ros2.ODOMETRY)
    wait_for(lambda: len(got.get(odom_key, [])) == len(valid), what="Odometry messages")
    odoms = [ts.deserialize_cdr(payload, ros2.ODOMETRY) for payload, _, _ in got[odom_key]]
    assert all(m.header.frame_id == "world" and m.child_frame_id == "r1" for m in odoms)
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odoms] == stamps
    np.testing.assert_array_equal([vec(m.pose.pose.position) for m in odoms], p[valid])  # the pose as measured
    for values, pick in ((ref.v, lambda m: m.twist.twist.linear), (ref.omega, lambda m: m.twist.twist.angular)):  # child frame
        np.testing.assert_allclose([vec(pick(m)) for m in odoms], values[valid], rtol=0, atol=1e-9 * np.abs(values[valid]).max())
    twist_var = np.array([np.reshape(m.twist.covariance, (6, 6)) for m in odoms])
    want_var = np.concatenate([ref.sigma_v, ref.sigma_omega], axis=1)[valid] ** 2
    known = np.isfinite(want_var).all(axis=1)
    np.testing.assert_allclose(np.diagonal(twist_var, axis1=1, axis2=2)[known], want_var[known], rtol=1e-6)
    assert not np.diagonal(twist_var, axis1=1, axis2=2)[~known].any() and all(not any(m.pose.covariance) for m in odoms)
    tokens = sorted(str(r.ok.key_expr) for r in client.liveliness().get("@ros2_lv/0/**") if r.ok)
    assert any("/NN/%/%/posedot" in k for k in tokens)
    twist_tokens = [k for k in tokens if "/MP/%/%/posedot/%posedot%r1%twist/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_" in k]
    assert len(twist_tokens) == 1 and twist_tokens[0].endswith("/::,10:,:,:,,")  # QoS as rmw_zenoh writes it
    assert {att[17:] for _, att, _ in got[twist_key]} == {ros2.gid(twist_tokens[0])}  # the GID is XXH3-128 of the token
    assert any("/MS/%/%/posedot/%vicon%r1%pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_" in k for k in tokens)
    sub.undeclare()


def test_accel_stamped_is_zero_for_a_constant_world_velocity_under_yaw(lab):
    from rosbags.typesys import Stores, get_typestore

    from posedot_service import ros2

    ts = get_typestore(Stores.ROS2_JAZZY)
    service, client = lab({"ROS2__PUBLISH": "true", "ESTIMATOR__MODES": '["causal"]'})
    got = []
    key = ros2.topic_key(0, "/posedot/yaw/accel", ros2.ACCEL_STAMPED)
    sub = client.declare_subscriber(key, lambda s: got.append(ts.deserialize_cdr(s.payload.to_bytes(), ros2.ACCEL_STAMPED)))
    settle(client)
    t = np.arange(200) / 200.0
    p = np.stack([1.0 * t, 0.0 * t, 0.0 * t], axis=1)  # 1 m/s along world x
    q = np.stack([np.cos(0.25 * t), 0 * t, 0 * t, np.sin(0.25 * t)], axis=1)  # yaw at 0.5 rad/s
    client.put("mocap/yaw/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
    ref = posedot.estimate(t, p, q, window=0.1, mode="causal")
    wait_for(lambda: len(got) == int(ref.valid.sum()), what="AccelStamped messages")
    linear = np.array([[m.accel.linear.x, m.accel.linear.y, m.accel.linear.z] for m in got])
    assert np.abs(linear).max() < 1e-6  # the world acceleration is zero, in any frame
    assert np.allclose(np.linalg.norm(ref.a[ref.valid], axis=1), 0.5, rtol=1e-3)  # posedot's own a, d/dt of v: −ω × v
    sub.undeclare()


def _ros_poses(n, seed):
    t = 1_700_000_000.0 + np.arange(n) / 200.0
    p, q = noisy(truth(t - t[0]), 3e-4, 0.1, seed=seed)
    return np.round(t * 1e9).astype(np.int64), p, q


def _tf(t_ns, parent, items):
    from test_ros2_inputs import T, _hdr

    from posedot_service import ros2_inputs

    return T[ros2_inputs.TF_MESSAGE](transforms=[
        T["geometry_msgs/msg/TransformStamped"](
            header=_hdr(int(t_ns), parent), child_frame_id=name,
            transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                                       rotation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))
        for name, p, q in items])


def test_every_ros2_input_type_turns_into_estimates_equal_to_the_core(lab):
    """Odometry per body, tf (one parent only), NamedPoseArray and RigidBodies into the service, on real sessions."""
    from test_ros2_inputs import T, _cdr, _hdr, _pose

    from posedot_service import ros2, ros2_inputs

    service, client = lab({"ROS2__ENABLED": "true", "ESTIMATOR__MODES": '["causal"]', "ROS2__ODOMETRY_POSE_TOPIC": "/{body}/odom",
                           "ROS2__TF_TOPIC": "/tf", "ROS2__TF_PARENT": "world", "ROS2__NAMED_POSE_ARRAY_TOPIC": "/poses",
                           "ROS2__RIGID_BODIES_TOPIC": "/rigid_bodies"})
    out = Collector(client, "posedot/*/state")
    settle(client)
    data = {name: _ros_poses(120, seed) for seed, name in enumerate(["od", "tfa", "tfb", "na", "nb", "ra", "rb"])}
    cdr = zenoh.Encoding.APPLICATION_CDR
    dds = ros2.dds_type_name
    for i in range(120):
        t = data["od"][0][i]
        odo = T[ros2_inputs.ODOMETRY](header=_hdr(int(t), "odom"), child_frame_id="base_link",
                                      pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(data["od"][1][i], data["od"][2][i]), covariance=np.zeros(36)),
                                      twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                                          linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0), angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                                          covariance=np.zeros(36)))
        client.put(f"0/od/odom/{dds(ros2_inputs.ODOMETRY)}/{ros2.TYPE_HASH[ros2_inputs.ODOMETRY]}", _cdr(odo, ros2_inputs.ODOMETRY), encoding=cdr)
        tf = _tf(t, "world", [(n, data[n][1][i], data[n][2][i]) for n in ("tfa", "tfb")])
        client.put(f"0/tf/{dds(ros2_inputs.TF_MESSAGE)}/{ros2.TYPE_HASH[ros2_inputs.TF_MESSAGE]}", _cdr(tf, ros2_inputs.TF_MESSAGE), encoding=cdr)
        for parent, child in (("tfa", "rotor"), ("map", "camera")):  # not children of tf_parent: not bodies
            client.put(f"0/tf/{dds(ros2_inputs.TF_MESSAGE)}/x", _cdr(_tf(t, parent, [(child, [0.0, 0, 0], [1.0, 0, 0, 0])]), ros2_inputs.TF_MESSAGE), encoding=cdr)
        named = T[ros2_inputs.NAMED_POSE_ARRAY](header=_hdr(int(t)), poses=[
            T["motion_capture_tracking_interfaces/msg/NamedPose"](name=n, pose=_pose(data[n][1][i], data[n][2][i])) for n in ("na", "nb")])
        client.put(f"0/poses/{dds(ros2_inputs.NAMED_POSE_ARRAY)}/TypeHashNotSupported", _cdr(named, ros2_inputs.NAMED_POSE_ARRAY), encoding=cdr)
        rigid = T[ros2_inputs.RIGID_BODIES](header=_hdr(int(t)), frame_number=i, rigidbodies=[
            T["mocap4r2_msgs/msg/RigidBody"](rigid_body_name=n, markers=[], pose=_pose(data[n][1][i], data[n][2][i])) for n in ("ra", "rb")])
        client.put(f"0/rigid_bodies/{dds(ros2_inputs.RIGID_BODIES)}/{ros2.TYPE_HASH[ros2_inputs.RIGID_BODIES]}", _cdr(rigid, ros2_inputs.RIGID_BODIES), encoding=cdr)
    client.put(f"0/poses/{dds(ros2_inputs.NAMED_POSE_ARRAY)}/x", b"\x00\x01\x00\x00garbage", encoding=cdr)
    for name, (t, p, q) in data.items():
        wait_for(lambda name=name: len(out.messages(name)) == 120, what=f"estimates of {name}")
        msgs = out.messages(name)
        assert [m["t_ns"] for m in msgs] == t.tolist()
        ref = posedot.estimate(t, p, q, window=0.1, mode="causal")
        got = np.array([m["v"] for m in msgs], dtype=float)
        np.testing.assert_allclose(got[ref.valid], ref.v[ref.valid], rtol=0, atol=1e-9 * np.abs(ref.v[ref.valid]).max())
    (_, status), = get(client, "posedot/@status")[0]
    assert "camera" not in status["bodies"] and "rotor" not in status["bodies"]  # of tf_parent's children only
    assert status["counters"].get("malformed") == 1
    tokens = [str(r.ok.key_expr) for r in client.liveliness().get("@ros2_lv/0/**") if r.ok]
    for topic, msgtype in (("%tf", ros2_inputs.TF_MESSAGE), ("%poses", ros2_inputs.NAMED_POSE_ARRAY), ("%od%odom", ros2_inputs.ODOMETRY)):
        assert any(f"/MS/%/%/posedot/{topic}/{dds(msgtype)}/RIHS01_" in k for k in tokens), topic


def _frame_states(session, key="posedot/frame"):
    got, lock = [], threading.Lock()

    def on(sample):
        with lock:
            got.append(msgpack.unpackb(sample.payload.to_bytes()))

    sub = session.declare_subscriber(key, on)
    return sub, got


def test_frames_in_frame_states_out_equal_per_body_states_and_core_batch(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]', "IMU": '{"f3": {"lever_arm": [0.1, 0.0, -0.02]}}'})
    _sub, frames = _frame_states(client)
    own = Collector(client, "posedot/f1/state")  # f2 and f3 have no subscriber of their own
    settle(client)
    t, p, q = _poses(n=200)
    for i in range(200):
        bodies = {"f1": {"p": p[i].tolist(), "q": q[i].tolist()}, "f2": {"p": (p[i] + 1).tolist(), "q": q[i].tolist()},
                  "f3": {"p": (p[i] - 1).tolist(), "q": q[i].tolist()}}
        if i == 120:
            bodies["f2"] = {"valid": False}  # tracking lost for one body of one frame
        client.put("mocap/frame", msgpack.packb({"t": float(t[i]), "bodies": bodies}), encoding=MP)
    wait_for(lambda: len(own.messages()) == 200 and sum(len(f["bodies"]) for f in frames) == 599, what="frame states")
    assert all(f["mode"] == "causal" and set(f) == {"t", "mode", "bodies"} for f in frames)
    assert [f["t"] for f in frames] == t.tolist()  # one message per frame, in order, t as carried
    by_body = {b: [dict(f["bodies"][b], t=f["t"]) for f in frames if b in f["bodies"]] for b in ("f1", "f2", "f3")}
    assert repr(by_body["f1"]) == repr(own.messages())  # the same state messages as on the body's own key (repr: NaN == NaN)
    _check_against_batch(by_body["f1"], t, p, q, 0.1, "causal")
    _check_against_batch(by_body["f3"], t, p - 1, q, 0.1, "causal")
    keep = np.arange(200) != 120
    f2 = by_body["f2"]
    assert [m["t"] for m in f2] == t[keep].tolist()
    ref = posedot.estimate(t, p + 1, q, window=0.1, mode="causal", valid=keep)
    assert np.allclose([m["omega"] for m in f2], ref.omega[keep], rtol=0, atol=1e-9 * np.nanmax(np.abs(ref.omega)), equal_nan=True)
    imu = posedot.VirtualImu([0.1, 0.0, -0.02]).measure(posedot.estimate(t, p - 1, q, window=0.1, mode="causal"))
    got = np.array([m["imu"]["gyro"] for m in by_body["f3"]])
    assert np.allclose(got, imu.gyro, rtol=0, atol=1e-9 * np.nanmax(np.abs(imu.gyro)), equal_nan=True)
    (_, status), = get(client, "posedot/@status")[0]
    assert status["config"]["frame_output"] == "posedot/frame"
    assert {b: (s["received"], s["estimated"], s["published"]) for b, s in status["bodies"].items()} == {
        "f1": (200, 200, 200), "f2": (200, 199, 199), "f3": (200, 200, 200)}


def test_a_late_subscriber_to_a_body_gets_its_states(lab, monkeypatch):
    import posedot_service.outputs as outputs_module

    monkeypatch.setattr(outputs_module, "MATCH_GRACE", 0.2)
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    t, p, q = _poses(n=300)

    def send(rows):
        for i in rows:
            client.put("mocap/frame", msgpack.packb({"t": float(t[i]), "bodies": {"late": {"p": p[i].tolist(), "q": q[i].tolist()}}}), encoding=MP)

    def counts():
        body = service.status()["bodies"].get("late", {})
        return body.get("estimated", 0), body.get("published", 0)

    send(range(100))
    wait_for(lambda: counts()[0] == 100, what="the first estimates")
    # nobody subscribes: once the new publisher's grace is over, estimates are made and not put
    sent = 100
    while counts()[0] == counts()[1]:
        assert sent < 150, "states were still put with nobody subscribed"
        send([sent])
        sent += 1
        wait_for(lambda sent=sent: counts()[0] == sent, what=f"the estimate of frame {sent - 1}")
    published = counts()[1]
    send(range(sent, 150))
    wait_for(lambda: counts()[0] == 150, what="frames up to 149 done")
    assert counts() == (150, published)  # nothing of these was put either
    assert [m["t"] for _, m in get(client, "posedot/late/state")[0]] == [t[149]]  # the history has it all the same
    out = Collector(client, "posedot/*/state")
    publisher = service.bodies.tracks["late"].publisher  # zenoh's matching status, which the worker polls before a cycle's puts
    wait_for(lambda: publisher.matching_status.matching and time.monotonic() >= service.outputs.next_match_poll, what="the subscriber matched")
    send(range(150, 300))
    wait_for(lambda: len(out.messages("late")) == 150, what="estimates after subscribing")
    assert [m["t"] for m in out.messages("late")] == t[150:].tolist()


def test_float_and_ns_bodies_side_by_side_keep_their_own_times_in_history(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    t, p, q = _poses(n=120)
    t_ns = (np.round((t - 1_700_000_000.0) * 1e9)).astype(np.int64) + 1_700_000_000 * 10**9 + 7  # not a multiple of 256
    for a in range(0, 120, 40):  # back to back: the two time types share cycles and folds
        client.put("mocap/secs/pose", msgpack.packb({"t": t[a : a + 40].tolist(), "p": p[a : a + 40].tolist(), "q": q[a : a + 40].tolist()}), encoding=MP)
        client.put("mocap/nanos/pose", msgpack.packb({"t_ns": t_ns[a : a + 40].tolist(), "p": p[a : a + 40].tolist(), "q": q[a : a + 40].tolist()}), encoding=MP)
    wait_for(lambda: service.status()["bodies"].get("nanos", {}).get("last_t") == int(t_ns[-1]), what="the ns body's last pose in history")
    ok, err = get(client, "posedot/nanos/state?_time=[..]")
    assert not err and [m["t_ns"] for _, m in ok] == t_ns.tolist()
    ok, err = get(client, "posedot/secs/state?_time=[..]")
    assert not err and [m["t"] for _, m in ok] == t.tolist()
    ok, err = get(client, "posedot/nanos/pose")
    assert [m["t_ns"] for _, m in ok] == t_ns.tolist()
    assert service.status()["bodies"]["secs"]["last_t"] == t[-1]


def test_a_failing_fold_is_counted_and_folding_goes_on(lab, monkeypatch):
    from posedot_service import history

    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    real = history.Histories.append
    failures = []

    def append_failing_once(self, slots, keys, rows):
        if not failures:
            failures.append(1)
            raise RuntimeError("injected")
        return real(self, slots, keys, rows)

    monkeypatch.setattr(history.Histories, "append", append_failing_once)
    t, p, q = _poses(n=60)
    client.put("mocap/one/pose", msgpack.packb({"t": t[:30].tolist(), "p": p[:30].tolist(), "q": q[:30].tolist()}), encoding=MP)
    wait_for(lambda: service.status()["counters"].get("fold_errors") == 1, what="the failed fold counted")
    client.put("mocap/one/pose", msgpack.packb({"t": t[30:].tolist(), "p": p[30:].tolist(), "q": q[30:].tolist()}), encoding=MP)
    wait_for(lambda: service.status()["bodies"]["one"]["last_t"] == t[-1], what="later poses folded")
    ok, err = get(client, "posedot/one/state")
    assert not err and ok[0][1]["t"] == t[-1]


def test_frames_count_bodies_past_max_bodies_and_outside_the_allow_list_once_a_frame(lab):
    capped, c1 = lab({"HISTORY__MAX_BODIES": "2", "ESTIMATOR__MODES": '["causal"]'})
    listed, c2 = lab({"INPUT__BODIES": '["a"]', "ESTIMATOR__MODES": '["causal"]'})
    t, p, q = _poses(n=10)
    for i in range(10):
        bodies = {b: {"p": p[i].tolist(), "q": q[i].tolist()} for b in ("a", "b", "c")}
        for client in (c1, c2):
            client.put("mocap/frame", msgpack.packb({"t": float(t[i]), "bodies": bodies}), encoding=MP)
    wait_for(lambda: capped.status()["bodies"].get("b", {}).get("received") == 10, what="the capped service's frames")
    wait_for(lambda: listed.status()["bodies"].get("a", {}).get("received") == 10, what="the listed service's frames")
    assert set(capped.status()["bodies"]) == {"a", "b"} and capped.status()["counters"]["rejected_body_samples"] == 10
    assert set(listed.status()["bodies"]) == {"a"} and listed.status()["counters"]["ignored_body_samples"] == 20


def test_poses_and_frames_of_one_body_are_taken_in_arrival_order(lab):
    # both input keys feed one body; with the worker stalled, one take finds both channels full
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=40)
    with service.lock:
        for i in range(40):
            pose = {"p": p[i].tolist(), "q": q[i].tolist()}
            if i % 2:
                client.put("mocap/frame", msgpack.packb({"t": float(t[i]), "bodies": {"mix": pose}}), encoding=MP)
            else:
                client.put("mocap/mix/pose", msgpack.packb({"t": float(t[i]), **pose}), encoding=MP)
            time.sleep(0.002)  # distinct arrival stamps, in put order
        time.sleep(0.5)  # a stall of the worker, not a wait on a result: both channels fill meanwhile
    wait_for(lambda: len(out.messages("mix")) == 40, what="every estimate, none rejected as out of order")
    assert [m["t"] for m in out.messages("mix")] == t.tolist()
    (_, status), = get(client, "posedot/@status")[0]
    assert status["bodies"]["mix"]["rejected"] == {}


# An epoch whose ns count a float64 cannot hold (53 bits): read through a float, it moves by up to 128 ns.
BIG_NS = 1_700_000_000_123_456_789


def test_ns_times_past_float_precision_are_kept_exactly(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=160)
    t_ns = BIG_NS + np.round((t - t[0]) * 1e9).astype(np.int64) + np.arange(160) % 7  # odd ns: no float holds them
    assert (t_ns.astype(np.float64).astype(np.int64) != t_ns).any()
    for i in range(160):  # single-pose messages, msgpack and JSON
        msg = {"t_ns": int(t_ns[i]), "p": p[i].tolist(), "q": q[i].tolist()}
        if i % 2:
            client.put("mocap/single/pose", msgpack.packb(msg), encoding=MP)
        else:
            client.put("mocap/single/pose", json.dumps(msg), encoding=JS)
    for a in range(0, 160, 40):  # batch messages
        client.put("mocap/batch/pose", msgpack.packb({"t_ns": t_ns[a : a + 40].tolist(), "p": p[a : a + 40].tolist(), "q": q[a : a + 40].tolist()}), encoding=MP)
    for i in range(160):  # frames
        client.put("mocap/frame", msgpack.packb({"t_ns": int(t_ns[i]), "bodies": {"framed": {"p": p[i].tolist(), "q": q[i].tolist()}}}), encoding=MP)
    wait_for(lambda: all(len(out.messages(b)) == 160 for b in ("single", "batch", "framed")), what="estimates")
    for body in ("single", "batch", "framed"):
        _check_against_batch(out.messages(body), t_ns, p, q, 0.1, "causal")
    ok, err = get(client, "posedot/single/state?_time=[..]")
    assert not err and [m["t_ns"] for _, m in ok] == t_ns.tolist()
    ok, err = get(client, "posedot/batch/pose")
    assert not err and [m["t_ns"] for _, m in ok] == t_ns.tolist()


def test_a_body_keeps_its_time_type_and_refuses_the_other(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal"]'})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=120)
    t_ns = np.round(t * 1e9).astype(np.int64)
    for i in range(120):
        client.put("mocap/mixed/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
        if i % 10 == 9:  # the same pose a moment later in int ns: refused, whatever its value
            client.put("mocap/mixed/pose", msgpack.packb({"t_ns": int(t_ns[i]) + 1000, "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
        if i == 60:
            client.put("mocap/mixed/pose", msgpack.packb({"t_ns": t_ns[i:i + 3].tolist(), "p": p[i:i + 3].tolist(), "q": q[i:i + 3].tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("mixed")) == 120, what="estimates of the float poses")
    wait_for(lambda: sum(service.status()["bodies"]["mixed"]["rejected"].values()) == 15, what="the ns poses counted")
    _check_against_batch(out.messages("mixed"), t, p, q, 0.1, "causal")
    assert service.status()["bodies"]["mixed"]["rejected"] == {"time_type": 15}
    assert service.status()["bodies"]["mixed"]["received"] == 135


def test_a_sample_window_in_the_service(lab):
    service, client = lab({"ESTIMATOR__MODES": '["causal", "centered"]', "ESTIMATOR__WINDOW_SAMPLES": "9"})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=120)
    client.put("mocap/w9/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("w9", "causal")) == 120, what="causal estimates")
    service.stop()
    wait_for(lambda: len(out.messages("w9", "centered")) == 120, what="centred estimates")
    for mode in ("causal", "centered"):
        msgs = out.messages("w9", mode)
        ref = posedot.estimate(t, p, q, window_samples=9, mode=mode)
        assert [m["n"] for m in msgs] == ref.n.tolist() and all(math.isnan(m["window"]) for m in msgs)
        for k in FIELDS:
            got, want = np.array([m[k] for m in msgs], dtype=float), getattr(ref, k)
            assert np.nanmax(np.abs(got - want)) <= 1e-9 * np.nanmax(np.abs(want)), (mode, k)


@pytest.mark.parametrize("smoothing", [(0.012, 0.007), None])  # fixed, and adaptive (the default)
def test_the_smoother_in_the_service(lab, smoothing):
    """method = "smoother": both modes equal the core's batch smoother, and a re-estimate query uses it too (adaptive:
    these 200 poses are within its settle time, so the re-estimate replays them from the segment's start)."""
    env = {"ESTIMATOR__MODES": '["causal", "centered"]', "ESTIMATOR__METHOD": "smoother", "ESTIMATOR__LAG": "0.04"}
    service, client = lab(env if smoothing is None else {**env, "ESTIMATOR__SMOOTHING": json.dumps(smoothing)})
    out = Collector(client, "posedot/*/state")
    settle(client)
    t, p, q = _poses(n=200)
    client.put("mocap/sm/pose", msgpack.packb({"t": t[:150].tolist(), "p": p[:150].tolist(), "q": q[:150].tolist()}), encoding=MP)
    for i in range(150, 200):  # pose by pose too
        client.put("mocap/sm/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
    wait_for(lambda: len(out.messages("sm", "causal")) == 200, what="causal estimates")
    ok, err = get(client, f"posedot/sm/estimate?_time=[{float(t[20])!r}..{float(t[120])!r}]")
    assert not err, err
    service.stop()
    wait_for(lambda: len(out.messages("sm", "centered")) == 200, what="centred estimates")
    for mode, lag in (("causal", 0.0), ("centered", 0.04)):
        msgs = out.messages("sm", mode)
        ref = posedot.estimate(t, p, q, method="smoother", lag=lag, mode=mode, smoothing=smoothing)
        assert [m["t"] for m in msgs] == t.tolist() and [m["valid"] for m in msgs] == ref.valid.tolist()
        assert all(m["window"] == lag for m in msgs)  # the smoother's lag
        for k in FIELDS:
            got, want = np.array([m[k] for m in msgs], dtype=float), getattr(ref, k)
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=k)
            assert np.nanmax(np.abs(got - want)) <= 1e-9 * np.nanmax(np.abs(want)), (mode, k)
    # the re-estimate runs the smoother on the retained poses (all 200 here), the service's default mode first
    states = [m for _, m in ok]
    ref = posedot.estimate(t, p, q, method="smoother", lag=0.04, mode="causal", smoothing=smoothing)
    assert [s["t"] for s in states] == t[20:121].tolist()
    got = np.array([s["omega"] for s in states])
    assert np.nanmax(np.abs(got - ref.omega[20:121])) <= 1e-9 * np.nanmax(np.abs(ref.omega))
