"""posedot against an rmw_zenoh implementation it shares no code with: zenoh-ros2-sdk (ROBOTIS, PyPI), a Python
rmw_zenoh client with its own keys, liveliness tokens, type hashing (RIHS01 from .msg text) and CDR (rosbags).

`posedot serve` runs as a subprocess with [ros2] enabled and publish on a port of its own; the SDK's ROS2Publisher
sends PoseStamped on /vicon/sdk1/pose, its ROS2Subscribers take TwistStamped, AccelStamped and Odometry from
/posedot/sdk1/..., and its graph discovery (get_topic_info: `ros2 topic info -v`) must list node "posedot". The
values must be posedot.estimate's on the same poses.

Offline: the SDK looks .msg files up in its registry directory first and clones them from git only where that has
none. The definitions are written here from rosbags' Jazzy store (generate_msgdef, rosbag2's concatenated ros2msg
text, split per type) into a directory made the registry's, and any git lookup fails the test instead of reaching
for the network. The SDK hashes that text itself. Runs in .venv-sdk; skipped where zenoh_ros2_sdk is not installed.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

zsdk = pytest.importorskip("zenoh_ros2_sdk")

from rosbags.typesys import Stores, get_typestore  # noqa: E402
from zenoh_ros2_sdk import message_registry  # noqa: E402
from zenoh_ros2_sdk.attachment import Attachment  # noqa: E402
from zenoh_ros2_sdk.qos import QosDurability, QosHistoryKind, QosProfile, QosReliability  # noqa: E402

import posedot  # noqa: E402

from helpers import stream  # noqa: E402
from zenoh_helpers import config, endpoint, free_port, settle, wait_for  # noqa: E402

BODY = "sdk1"
N = 200
RATE = 100.0  # Hz: 0.01 s a pose, ~10 in the service's default 0.1 s window
T0_NS = 1_700_000_000_123_456_789  # Unix-epoch stamps, not whole seconds: sec and nanosec both carry
POSE, TWIST, ACCEL, ODOM = "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/AccelStamped", "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
LEVER_ARM = (0.1, -0.05, 0.02)  # the body's virtual IMU ([imu.sdk1])
TOPICS = {TWIST: f"/posedot/{BODY}/twist", ACCEL: f"/posedot/{BODY}/accel", ODOM: f"/posedot/{BODY}/odom", IMU: f"/posedot/{BODY}/imu"}
POSE_TOPIC = f"/vicon/{BODY}/pose"


def write_definitions(root: Path, types) -> None:
    """<root>/<pkg>/msg/<Name>.msg for each type and everything it references, as the SDK's registry lays them out."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for typename in types:
        text, _ = store.generate_msgdef(typename, ros_version=2)
        parts = re.split(r"^=+\nMSG: (\S+)\n", text, flags=re.M)
        for name, body in [(typename, parts[0]), *zip(parts[1::2], parts[2::2])]:
            pkg, *_, base = name.split("/")
            path = root / pkg / "msg" / f"{base}.msg"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)


@contextlib.contextmanager
def offline_registry(tmp: Path, msgdir: Path, git_lookups: list):
    """The SDK's message registry made msgdir's, and any git lookup recorded and refused: nothing downloads."""
    def offline(what):
        def refuse(*args, **kwargs):
            git_lookups.append((what, args))
            raise RuntimeError(f"offline: {args} is not in {msgdir}")
        return refuse

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ZENOH_ROS2_SDK_CACHE", str(tmp / "cache"))
        mp.setattr(message_registry, "get_message_file_path", offline("get_message_file_path"))
        mp.setattr(message_registry, "clone_to_cache", offline("clone_to_cache"))
        mp.setattr(message_registry, "_registry", message_registry.MessageRegistry(str(msgdir)))
        yield


def trajectory(t_ns: np.ndarray):
    """A smooth pose: p(τ) and q(τ) = Rz(0.6τ)·Rx(0.4 sin 1.1τ) (wxyz), τ in s from the first stamp."""
    tau = (t_ns - t_ns[0]) / 1e9
    p = np.stack([0.8 * np.sin(1.3 * tau), 0.5 * np.cos(0.9 * tau), 0.3 * tau + 0.1 * tau**2], axis=1)
    yaw, roll = 0.6 * tau, 0.4 * np.sin(1.1 * tau)
    cy, sy, cr, sr = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(roll / 2), np.sin(roll / 2)
    q = np.stack([cy * cr, cy * sr, sy * sr, sy * cr], axis=1)  # [cy,0,0,sy] ⊗ [cr,sr,0,0]
    return p, q


def _status(client):
    for r in client.get("posedot/@status", timeout=2.0):
        if r.ok is not None:
            reply = json.loads(r.ok.payload.to_string())
            return reply if reply.get("health") == "ok" else None
    return None


def _vec(v) -> list:
    return [v.x, v.y, v.z]


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture(scope="module")
def exchange(tmp_path_factory):
    """Runs the whole exchange once: the service up, the SDK's poses in, its subscriptions' messages and raw
    attachments out, the SDK's view of the graph while all are live; then SIGTERM. Returns what was seen."""
    tmp = tmp_path_factory.mktemp("ros2_sdk")
    msgdir = tmp / "msg"
    write_definitions(msgdir, [POSE, TWIST, ACCEL, ODOM, IMU])
    git_lookups = []
    port = free_port()
    log = open(tmp / "serve.log", "w+")
    env = {**os.environ, "POSEDOT_ROS2__ENABLED": "true", "POSEDOT_ROS2__PUBLISH": "true",
           "POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_HISTORY__DIR": "", f"POSEDOT_IMU__{BODY}__LEVER_ARM": json.dumps(LEVER_ARM)}
    proc = subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", endpoint(port)], env=env, stderr=log, text=True)
    client = zenoh.open(config(connect=endpoint(port)))
    sdk_objects, session_mgr = [], None
    seen = {"git_lookups": git_lookups, "log": lambda: (log.seek(0), log.read())[1]}
    try:
        with offline_registry(tmp, msgdir, git_lookups):
            settle(client, timeout=60)
            wait_for(lambda: _status(client), timeout=120, what="posedot serve healthy (kernels compiled)")

            kw = {"router_ip": "127.0.0.1", "router_port": port, "domain_id": 0}
            received = {t: [] for t in TOPICS}
            attachments = {t: [] for t in TOPICS}
            lock = threading.Lock()

            def keep(table, key):
                def on(item):
                    with lock:
                        table[key].append(item)
                return on

            subs = {t: zsdk.ROS2Subscriber(topic, t, keep(received, t), node_name="sdk_listener", **kw) for t, topic in TOPICS.items()}
            sdk_objects += subs.values()
            pub = zsdk.ROS2Publisher(POSE_TOPIC, POSE, node_name="sdk_vicon", **kw)
            sdk_objects.append(pub)
            session_mgr = zsdk.ZenohSession.get_instance("127.0.0.1", port)
            # the attachments, parsed by the SDK's own Attachment on the same data keys its subscribers use
            raw = [session_mgr.session.declare_subscriber(s.keyexpr, lambda sample, t=t: keep(attachments, t)(
                (sample.attachment.to_bytes() if sample.attachment is not None else None, time.time_ns())))
                for t, s in subs.items()]
            # a query through the SDK's session follows its declarations over the link: posedot knows them then
            wait_for(lambda: any(r.ok is not None for r in session_mgr.session.get("posedot/@status", timeout=5.0)),
                     timeout=30, what="@status through the SDK's session")

            store = session_mgr.store
            Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
            Pose, Point, Quaternion = (store.types[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
            t_ns = T0_NS + np.arange(N, dtype=np.int64) * int(1e9 / RATE)
            p, q = trajectory(t_ns)
            sent_from = time.time_ns()
            for i in range(N):
                sec, nsec = divmod(int(t_ns[i]), 1_000_000_000)
                pub.publish(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="world"),
                            pose=Pose(position=Point(x=p[i, 0], y=p[i, 1], z=p[i, 2]),
                                      orientation=Quaternion(x=q[i, 1], y=q[i, 2], z=q[i, 3], w=q[i, 0])))
                time.sleep(0.002)  # the SDK's publisher puts with zenoh's default congestion control, drop

            ref = posedot.estimate(t_ns, p, q, window=0.1, mode="causal")
            n_valid = int(ref.valid.sum())
            try:
                wait_for(lambda: all(len(v) >= n_valid for v in received.values()) and all(len(v) >= n_valid for v in attachments.values()),
                         timeout=30, what=f"{n_valid} messages on each of {list(TOPICS.values())}")
            except AssertionError:
                pass  # the test says what is missing
            time.sleep(0.3)  # anything past the expected count would show up too
            graph = {topic: zsdk.get_topic_info(topic, verbose=True, timeout=2.0, **kw) for topic in [POSE_TOPIC, *TOPICS.values()]}
            names = zsdk.get_topic_names_and_types(timeout=2.0, **kw)
            for s in raw:
                s.undeclare()
            with lock:
                seen |= {"t_ns": t_ns, "p": p, "q": q, "ref": ref, "received": {k: list(v) for k, v in received.items()},
                         "attachments": {k: list(v) for k, v in attachments.items()}, "graph": graph, "names": names,
                         "hashes": {t: s.type_hash for t, s in subs.items()} | {POSE: pub.type_hash},
                         "sent_from": sent_from, "status": _status(client)}
    finally:
        for o in sdk_objects:
            o.close()
        if session_mgr is not None:
            session_mgr.close()
        client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                seen["returncode"] = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                seen["returncode"] = "did not stop within 60 s of SIGTERM"
        else:
            seen["returncode"] = f"exited early with {proc.returncode}"
    yield seen
    log.close()


def _close(got, want, what):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, f"{what}: shape {got.shape} != {want.shape}"
    scale = max(float(np.max(np.abs(want))), 1e-300)
    err = float(np.max(np.abs(got - want)))
    assert err <= 1e-9 * scale, f"{what}: worst error {err:.3g}, {err / scale:.3g} of its largest {scale:.3g}"


def _by_stamp(seen, msgtype):
    msgs = seen["received"][msgtype]
    stamps = [_stamp(m) for m in msgs]
    ref = seen["ref"]
    want = [int(t) for t in seen["t_ns"][ref.valid]]
    assert len(stamps) == len(set(stamps)), f"{msgtype}: a stamp came twice"
    assert sorted(stamps) == want, (f"{msgtype}: {len(stamps)} messages, {len(want)} valid estimates; missing "
                                    f"{sorted(set(want) - set(stamps))[:5]}, unexpected {sorted(set(stamps) - set(want))[:5]}\n"
                                    + seen["log"]()[-3000:])
    order = np.argsort(stamps)
    return [msgs[k] for k in order], np.flatnonzero(ref.valid)


def test_sdk_poses_in_twist_accel_odometry_out_equal_estimate(exchange):
    seen = exchange
    assert not seen["git_lookups"], f"the SDK looked for definitions in git: {seen['git_lookups']}"
    assert seen["returncode"] == 0, f"posedot serve after SIGTERM: {seen['returncode']}\n{seen['log']()[-3000:]}"
    ref = seen["ref"]
    assert ref.valid.sum() == N - 2  # causal, min_samples 3: all but the first two poses

    twists, rows = _by_stamp(seen, TWIST)
    assert {m.header.frame_id for m in twists} == {BODY}
    _close([_vec(m.twist.linear) for m in twists], ref.v[rows], "TwistStamped.linear vs v")
    _close([_vec(m.twist.angular) for m in twists], ref.omega[rows], "TwistStamped.angular vs omega")
    assert np.max(np.abs(ref.omega[rows])) > 0.5 and np.max(np.abs(ref.v[rows])) > 0.5  # a trajectory that moves

    accels, rows = _by_stamp(seen, ACCEL)
    assert {m.header.frame_id for m in accels} == {BODY}
    _close([_vec(m.accel.linear) for m in accels], ref.a[rows] + np.cross(ref.omega[rows], ref.v[rows]), "AccelStamped.linear vs a + omega x v")
    _close([_vec(m.accel.angular) for m in accels], ref.alpha[rows], "AccelStamped.angular vs alpha")

    odoms, rows = _by_stamp(seen, ODOM)
    assert {(m.header.frame_id, m.child_frame_id) for m in odoms} == {("world", BODY)}
    _close([_vec(m.pose.pose.position) for m in odoms], seen["p"][rows], "Odometry position vs the poses sent")
    o = [m.pose.pose.orientation for m in odoms]
    _close([[x.w, x.x, x.y, x.z] for x in o], seen["q"][rows], "Odometry orientation vs the poses sent")
    _close([_vec(m.twist.twist.linear) for m in odoms], ref.v[rows], "Odometry twist.linear vs v")
    _close([_vec(m.twist.twist.angular) for m in odoms], ref.omega[rows], "Odometry twist.angular vs omega")
    # σ against posedot.StreamingEstimator's (the service's MultiStreamingEstimator equals it exactly), not estimate's:
    # on this noise-free fit the residuals are near rounding, and the streamed σ agree with the batch ones only to
    # ~1e-3 of the largest (to ~1e-10 once the poses carry mocap noise)
    streamed = stream(seen["t_ns"], seen["p"], seen["q"], window=0.1, mode="causal")
    assert np.array_equal(streamed.valid, ref.valid)
    sigma2 = np.nan_to_num(np.concatenate([streamed.sigma_v[rows], streamed.sigma_omega[rows]], axis=1) ** 2)  # n = 3: unknown, 0
    _close([np.asarray(m.twist.covariance).reshape(6, 6) for m in odoms], [np.diag(s) for s in sigma2], "Odometry twist covariance")
    assert all(not np.any(m.pose.covariance) for m in odoms)  # position_stddev unset: unknown

    imus, rows = _by_stamp(seen, IMU)
    imu = posedot.VirtualImu(lever_arm=LEVER_ARM)
    reading = imu.measure(ref)
    assert {m.header.frame_id for m in imus} == {f"{BODY}_imu"}
    _close([_vec(m.linear_acceleration) for m in imus], reading.accel[rows], "Imu.linear_acceleration vs eq. 47")
    _close([_vec(m.angular_velocity) for m in imus], reading.gyro[rows], "Imu.angular_velocity vs omega")
    _, accel_cov = imu.covariances(streamed)
    known = np.isfinite(accel_cov[rows]).all(axis=(1, 2))
    got_cov = np.array([np.asarray(m.linear_acceleration_covariance).reshape(3, 3) for m in imus])
    _close(got_cov[known], accel_cov[rows][known], "Imu.linear_acceleration_covariance vs σ through eq. 47")
    assert not got_cov[~known].any() and all(not np.any(m.orientation_covariance) for m in imus)

    assert seen["status"], "posedot serve not healthy after the exchange"
    body = seen["status"]["bodies"][BODY]  # posedot's own count of what came in
    assert (body["received"], body["rejected"]) == (N, {}), body


def test_attachments_parse_with_the_sdks_attachment(exchange):
    """rmw_zenoh's 33 bytes: sequence number from 1, source time (wall clock at publication), 16-byte GID per publisher."""
    seen = exchange
    gids = set()
    for msgtype, items in seen["attachments"].items():
        assert len(items) == N - 2, f"{msgtype}: {len(items)} samples on the data key"
        assert all(raw is not None and len(raw) == 33 for raw, _ in items), f"{msgtype}: attachment lengths {sorted({len(r or b'') for r, _ in items})}"
        parsed = [Attachment.from_bytes(raw) for raw, _ in items]
        assert [a.sequence_id for a in parsed] == list(range(1, N - 1)), msgtype
        assert {len(a.gid) for a in parsed} == {16} and len({a.gid for a in parsed}) == 1, msgtype
        assert all(seen["sent_from"] <= a.timestamp_ns <= arrived for a, (_, arrived) in zip(parsed, items)), msgtype
        gids.add(parsed[0].gid)
    assert len(gids) == len(TOPICS)  # a GID per publisher


def test_sdk_graph_lists_posedot_publishing_the_estimates_and_subscribing_to_the_poses(exchange):
    seen = exchange
    graph, hashes = seen["graph"], seen["hashes"]
    info = graph[POSE_TOPIC]
    assert info is not None, f"{POSE_TOPIC} not in the SDK's graph"
    subs = [e for e in info.subscribers if e.node_name == "posedot"]
    assert len(subs) == 1, f"subscribers of {POSE_TOPIC}: {info.subscribers}"
    assert (subs[0].node_namespace, subs[0].topic_type, subs[0].type_hash) == ("/", POSE, hashes[POSE])
    assert [e.node_name for e in info.publishers] == ["sdk_vicon"]
    for msgtype, topic in TOPICS.items():
        info = graph[topic]
        assert info is not None, f"{topic} not in the SDK's graph"
        pubs = [e for e in info.publishers if e.node_name == "posedot"]
        assert len(pubs) == 1 and info.publisher_count == 1, f"publishers of {topic}: {info.publishers}"
        # the SDK hashed the definitions itself: its subscription's key and posedot's token carry the same RIHS01
        assert (pubs[0].node_namespace, pubs[0].topic_type, pubs[0].type_hash) == ("/", msgtype, hashes[msgtype])
        qos = QosProfile.decode(pubs[0].qos)  # the SDK's reading of rmw_zenoh's QoS chunk
        assert (qos.reliability, qos.durability, qos.history_kind, qos.history_depth) == (
            QosReliability.RELIABLE, QosDurability.VOLATILE, QosHistoryKind.KEEP_LAST, 10), pubs[0].qos
        assert [e.node_name for e in info.subscribers] == ["sdk_listener"]
    names = dict(seen["names"])
    for msgtype, topic in [(POSE, POSE_TOPIC), *((t, s) for t, s in TOPICS.items())]:
        assert names.get(topic) == [msgtype], f"{topic}: {names.get(topic)}"


def test_every_input_type_from_sdk_publishers_turns_into_estimates(tmp_path):
    """Odometry, tf, NamedPoseArray and RigidBodies from the SDK's publishers into `posedot serve`: each body's
    states equal posedot.estimate on its poses, and the SDK's graph lists posedot subscribing to each topic."""
    from posedot_service import ros2_inputs

    msgdir = tmp_path / "msg"
    write_definitions(msgdir, [ros2_inputs.ODOMETRY, ros2_inputs.TF_MESSAGE, "geometry_msgs/msg/Pose", "std_msgs/msg/Header",
                               "geometry_msgs/msg/Point"])
    for name, text in ros2_inputs.DEFINITIONS.items():  # the two mocap packages' types: their definitions as posedot hashes them
        pkg, _, base = name.split("/")
        (msgdir / pkg / "msg").mkdir(parents=True, exist_ok=True)
        (msgdir / pkg / "msg" / f"{base}.msg").write_text(text.replace("motion_capture_tracking_interfaces/", "").replace("mocap4r2_msgs/", ""))
    git_lookups: list = []
    port = free_port()
    env = {**os.environ, "POSEDOT_ROS2__ENABLED": "true", "POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_HISTORY__DIR": "",
           "POSEDOT_ROS2__ODOMETRY_POSE_TOPIC": "/{body}/odom", "POSEDOT_ROS2__TF_TOPIC": "/tf", "POSEDOT_ROS2__TF_PARENT": "world",
           "POSEDOT_ROS2__NAMED_POSE_ARRAY_TOPIC": "/poses", "POSEDOT_ROS2__RIGID_BODIES_TOPIC": "/rigid_bodies"}
    proc = subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", endpoint(port)], env=env, stderr=subprocess.DEVNULL)
    client = zenoh.open(config(connect=endpoint(port)))
    states, lock, objects, session_mgr = {}, threading.Lock(), [], None

    def on_state(sample):
        import msgpack

        m = msgpack.unpackb(sample.payload.to_bytes())
        with lock:
            states.setdefault(str(sample.key_expr).split("/")[1], []).append(m)

    sub = client.declare_subscriber("posedot/*/state", on_state)
    try:
        with offline_registry(tmp_path, msgdir, git_lookups):
            settle(client, timeout=60)
            wait_for(lambda: _status(client), timeout=120, what="posedot serve healthy")
            kw = {"router_ip": "127.0.0.1", "router_port": port, "domain_id": 0}
            pubs = {
                "odom": zsdk.ROS2Publisher("/od1/odom", ros2_inputs.ODOMETRY, node_name="sdk_odom", **kw),
                "tf": zsdk.ROS2Publisher("/tf", ros2_inputs.TF_MESSAGE, node_name="sdk_tf", **kw),
                "named": zsdk.ROS2Publisher("/poses", ros2_inputs.NAMED_POSE_ARRAY, node_name="sdk_mct", **kw),
                "rigid": zsdk.ROS2Publisher("/rigid_bodies", ros2_inputs.RIGID_BODIES, node_name="sdk_m4r", **kw),
            }
            objects += pubs.values()
            session_mgr = zsdk.ZenohSession.get_instance("127.0.0.1", port)
            wait_for(lambda: any(r.ok is not None for r in session_mgr.session.get("posedot/@status", timeout=5.0)),
                     timeout=30, what="@status through the SDK's session")
            T = session_mgr.store.types
            t_ns = T0_NS + np.arange(N, dtype=np.int64) * int(1e9 / RATE)
            p, q = trajectory(t_ns)
            offsets = {"od1": 0.0, "tf1": 1.0, "na1": 2.0, "rb1": 3.0}  # each body its own place
            pose = lambda k, b: T["geometry_msgs/msg/Pose"](  # noqa: E731
                position=T["geometry_msgs/msg/Point"](x=p[k, 0] + offsets[b], y=p[k, 1], z=p[k, 2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=q[k, 1], y=q[k, 2], z=q[k, 3], w=q[k, 0]))
            for k in range(N):
                sec, nsec = divmod(int(t_ns[k]), 1_000_000_000)
                header = lambda frame: T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame)  # noqa: E731,B023
                zeros = np.zeros(36)
                twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                     angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
                pubs["odom"].publish(header=header("odom"), child_frame_id="base_link",
                                     pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(k, "od1"), covariance=zeros),
                                     twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zeros))
                tr = pose(k, "tf1")
                pubs["tf"].publish(transforms=[T["geometry_msgs/msg/TransformStamped"](
                    header=header("world"), child_frame_id="tf1", transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=tr.position.x, y=tr.position.y, z=tr.position.z), rotation=tr.orientation))])
                pubs["named"].publish(header=header("world"), poses=[
                    T["motion_capture_tracking_interfaces/msg/NamedPose"](name="na1", pose=pose(k, "na1"))])
                pubs["rigid"].publish(header=header("world"), frame_number=k, rigidbodies=[
                    T["mocap4r2_msgs/msg/RigidBody"](rigid_body_name="rb1", markers=[], pose=pose(k, "rb1"))])
                time.sleep(0.002)
            ref = posedot.estimate(t_ns, p, q, window=0.1, mode="causal")
            wait_for(lambda: all(len(states.get(b, [])) >= N for b in offsets), timeout=30, what="the states of every body")
            graph = {topic: zsdk.get_topic_info(topic, verbose=True, timeout=2.0, **kw) for topic in ("/od1/odom", "/tf", "/poses", "/rigid_bodies")}
    finally:
        for o in objects:
            o.close()
        if session_mgr is not None:
            session_mgr.close()
        sub.undeclare()
        client.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    assert not git_lookups, git_lookups
    for body in offsets:
        msgs = states[body]
        assert [m["t_ns"] for m in msgs] == t_ns.tolist(), body
        got = np.array([m["v"] for m in msgs], dtype=float)
        _close(got[ref.valid], ref.v[ref.valid], f"{body}: v")
        _close(np.array([m["p"] for m in msgs], dtype=float) - [offsets[body], 0, 0], p, f"{body}: p")
    for topic, info in graph.items():
        assert info is not None and any(e.node_name == "posedot" for e in info.subscribers), f"{topic}: {info}"
