"""posedot view: a WebSocket client sees Foxglove's advertised channels and the service's states; the MCAP and the .rrd read back."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import subprocess
import sys
import threading
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
import websockets
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from posedot.client import Client
from posedot.view import FoxgloveSink, view
from posedot.view.rerun_sink import RerunSink
from posedot_service import Service, load_settings

from zenoh_helpers import Collector, config, endpoint, free_port, settle, wait_for

MP = zenoh.Encoding("application/msgpack")
QUANTITIES = ("v", "omega", "a", "alpha", "v_world", "a_world")
SIGMAS = {"v": "sigma_v", "omega": "sigma_omega", "a": "sigma_a", "alpha": "sigma_alpha"}
TOPICS = {f"/posedot/arm/{q}" for q in (*QUANTITIES, "imu")} | {"/tf"}


def poses(k0: int, n: int):
    k = np.arange(k0, k0 + n)
    t = 10.0 + k / 100.0
    ang = 0.8 * (t - 10.0)
    q = np.stack([np.cos(ang / 2), 0 * ang, np.sin(ang / 2) * 0.6, np.sin(ang / 2) * 0.8], axis=1)
    p = np.stack([np.sin(t), np.cos(2 * t), 0.1 * t], axis=1)
    return {"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}


def frame_transform_class(schema: bytes):
    """The protobuf class of a channel's advertised FileDescriptorSet (the schema travels with the data)."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.FrameTransform"))


def same(got, want) -> None:
    """Equal to the bit, null standing for NaN."""
    np.testing.assert_array_equal([np.nan if x is None else x for x in got], want)


def check_message(topic: str, msg, state: dict) -> None:
    """A decoded channel message against the state message it came from: the same numbers, to the bit."""
    quantity = topic.rsplit("/", 1)[-1]
    if topic == "/tf":
        assert msg.parent_frame_id == "world" and msg.child_frame_id == state["body"]
        assert [msg.translation.x, msg.translation.y, msg.translation.z] == state["p"]
        w, x, y, z = state["q"]
        assert [msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w] == [x, y, z, w]
        return
    if quantity == "imu":
        same([msg["accel"][c] for c in "xyz"], state["imu"]["accel"])
        same([msg["gyro"][c] for c in "xyz"], state["imu"]["gyro"])
        return
    same([msg[c] for c in "xyz"], state[quantity])
    assert msg["valid"] == state["valid"]
    if quantity in SIGMAS:
        same([msg[f"sigma_{c}"] for c in "xyz"], state[SIGMAS[quantity]])


@pytest.fixture
def lab(tmp_path):
    port = free_port()
    env = {"POSEDOT_INSTANCE": f"view{port}", "POSEDOT_ESTIMATOR__MODES": '["causal"]', "POSEDOT_HISTORY__DIR": "",
           "POSEDOT_IMU__arm__LEVER_ARM": "[0.01, 0, 0]", "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block"}
    server = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), server)
    service.start()
    wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled")  # a cold numba cache takes minutes
    raw = zenoh.open(config(connect=endpoint(port)))
    out = Collector(raw, "posedot/*/state")
    settle(raw)
    client = Client(connect=endpoint(port))
    sink = FoxgloveSink(port=0, mcap=tmp_path / "view.mcap")
    stop, ready = threading.Event(), threading.Event()
    counts: dict = {}
    thread = threading.Thread(target=lambda: counts.update(view(client, [sink], stop=stop, ready=ready)), daemon=True)
    thread.start()
    ready.wait(10)
    settle(client.session)
    yield {"endpoint": endpoint(port), "raw": raw, "out": out, "sink": sink, "mcap": tmp_path / "view.mcap", "stop": stop, "thread": thread, "counts": counts}
    stop.set()
    thread.join(10)
    sink.close()
    client.close()
    service.stop()
    raw.close()
    server.close()


def send(raw, k0: int, n: int) -> None:
    raw.put("mocap/arm/pose", msgpack.packb(poses(k0, n)), encoding=MP, congestion_control=zenoh.CongestionControl.BLOCK)


async def watch_websocket(port: int, raw, out, n_first: int, n_more: int) -> tuple[dict, list]:
    """Advertised channels once the first states are in; then every message of the next n_more states on every channel."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        channels: dict = {}
        info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert info["op"] == "serverInfo"
        while {c["topic"] for c in channels.values()} != TOPICS:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        subs = {k + 1: c for k, c in enumerate(channels.values())}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c["id"]} for s, c in subs.items()]}))
        await asyncio.sleep(0.5)
        send(raw, n_first, n_more)
        got = []
        while len(got) < n_more * len(TOPICS):
            frame = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                got.append((subs[sub_id], log_time, frame[13:]))
        return channels, got


def test_foxglove_websocket_and_mcap_carry_the_services_states(lab):
    raw, out, sink = lab["raw"], lab["out"], lab["sink"]
    send(raw, 0, 50)  # the first states make the channels
    wait_for(lambda: sink.logged == 50, timeout=60, what="the first states in the view")
    channels, got = asyncio.run(watch_websocket(sink.port, raw, out, 50, 40))
    assert {c["topic"] for c in channels.values()} == TOPICS
    assert all(c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema" for c in channels.values() if c["topic"] != "/tf")
    tf = next(c for c in channels.values() if c["topic"] == "/tf")
    assert tf["encoding"] == "protobuf" and tf["schemaName"] == "foxglove.FrameTransform"
    transform = frame_transform_class(base64.b64decode(tf["schema"]))
    wait_for(lambda: len(out.messages("arm")) == 90, what="every state at the collector")
    by_ns = {round(m["t"] * 1e9): m for m in out.messages("arm")}
    seen = set()
    for channel, log_time, payload in got:
        state = by_ns[log_time]  # the viewers' timeline is the state's own time
        check_message(channel["topic"], transform.FromString(payload) if channel["topic"] == "/tf" else json.loads(payload), state)
        seen.add((channel["topic"], log_time))
    assert len(seen) == 40 * len(TOPICS)  # each state once on each channel
    # the MCAP: the same channels, every state from the first
    lab["stop"].set()
    lab["thread"].join(10)
    sink.close()
    assert lab["counts"] == {"states": 90, "dropped": 0, "sink_errors": 0}
    with open(lab["mcap"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == TOPICS
        per_topic: dict = {}
        for schema, channel, message in reader.iter_messages():
            decoded = frame_transform_class(schema.data).FromString(message.data) if channel.topic == "/tf" else json.loads(message.data)
            check_message(channel.topic, decoded, by_ns[message.log_time])
            per_topic.setdefault(channel.topic, []).append(message.log_time)
    assert all(sorted(v) == sorted(by_ns) for v in per_topic.values()) and set(per_topic) == TOPICS


def test_nan_goes_out_as_null(lab):
    from posedot.client.records import State
    from posedot.view.topics import vector_messages

    raw, sink = lab["raw"], lab["sink"]
    send(raw, 0, 2)  # two poses: too few for a window, so every estimate is NaN
    wait_for(lambda: sink.logged == 2, timeout=60, what="the invalid states in the view")
    state = State.from_message(lab["out"].messages("arm")[0])
    assert not state.valid
    msgs = vector_messages(state, 1)
    assert msgs["omega"]["x"] is None and msgs["imu"]["gyro"]["z"] is None and json.dumps(msgs, allow_nan=False)
    with pytest.raises(ValueError, match="server port or an MCAP"):
        FoxgloveSink(port=None, mcap=None)


class Boom:
    def log(self, state):
        raise RuntimeError("a viewer that fails")


class Keep:
    def __init__(self):
        self.states = []

    def log(self, state):
        self.states.append(state)


def test_a_failing_sink_is_counted_and_the_others_go_on(lab):
    client = Client(session=lab["raw"])
    keep, counts, ready = Keep(), {}, threading.Event()
    thread = threading.Thread(target=lambda: counts.update(view(client, [Boom(), keep], body="arm", duration=4.0, ready=ready)))
    thread.start()
    ready.wait(10)
    settle(lab["raw"])
    send(lab["raw"], 0, 30)
    thread.join(30)
    assert len(keep.states) == 30 and counts == {"states": 30, "dropped": 0, "sink_errors": 30}


def test_rerun_recording_reads_back_with_the_services_states(lab, tmp_path):
    sink, counts, ready = RerunSink(rrd=tmp_path / "view.rrd"), {}, threading.Event()
    thread = threading.Thread(target=lambda: counts.update(view(Client(session=lab["raw"]), [sink], body="arm", duration=4.0, ready=ready)))
    thread.start()
    ready.wait(10)
    settle(lab["raw"])
    send(lab["raw"], 0, 30)
    thread.join(30)
    sink.close()
    assert counts == {"states": 30, "dropped": 0, "sink_errors": 0}
    states = {round(m["t"] * 1e9): m for m in lab["out"].messages("arm")}
    rows: dict = {}
    for chunk in RrdReader(tmp_path / "view.rrd").stream():
        batch = chunk.to_record_batch()
        if "t" not in batch.schema.names:
            continue
        ts = batch.column("t").cast("int64").to_pylist()
        for name in batch.schema.names:
            if ":" in name:
                rows.setdefault((chunk.entity_path, name), {}).update(zip(ts, batch.column(name).to_pylist()))
    for field in ("v", "omega", "a", "alpha", "sigma_omega"):
        got = rows[(f"/plots/arm/{field}", "Scalars:scalars")]
        assert sorted(got) == sorted(states)
        for ns, values in got.items():
            same(values, states[ns][field])
    gyro = rows[("/plots/arm/imu_gyro", "Scalars:scalars")]
    assert all(np.array_equal(np.array(v, dtype=float), states[ns]["imu"]["gyro"], equal_nan=True) for ns, v in gyro.items())
    translation = rows[("/world/arm", "Transform3D:translation")]
    assert sorted(translation) == sorted(states)
    for ns, p in translation.items():
        np.testing.assert_allclose(p[0], states[ns]["p"], rtol=1e-6)  # Rerun keeps translations in float32
    arrows = rows[("/world/arm/v", "Arrows3D:vectors")]
    assert sorted(arrows) == sorted(ns for ns, m in states.items() if m["valid"])  # arrows only where the estimate is valid


def test_posedot_view_records_an_mcap_in_one_command(lab, tmp_path):
    path = tmp_path / "cli.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "posedot", "view", "--no-server", "--mcap", str(path), "--duration", "6",
                             "--connect", lab["endpoint"]], stderr=subprocess.PIPE, text=True)
    k = 0
    while proc.poll() is None and k < 2000:  # poses until it stops: however long its start takes, some arrive after it
        send(lab["raw"], k, 1)
        k += 1
        time.sleep(0.01)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    shown = int(err.split(" states shown")[0].rsplit(" ", 1)[-1])
    assert f"recording to {path}" in err and shown > 10 and f"{shown} states shown, 0 dropped, 0 failed" in err
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert {c.topic for c in reader.get_summary().channels.values()} == TOPICS
        assert Counter(channel.topic for _, channel, _ in reader.iter_messages()) == {t: shown for t in TOPICS}
    assert subprocess.run([sys.executable, "-m", "posedot", "view", "--no-server"], capture_output=True, text=True).returncode == 2


def test_two_modes_go_on_their_own_topics_and_the_pose_once(tmp_path):
    from posedot.client import State

    base = {"body": "b", "p": [1.0, 2.0, 3.0], "q": [1.0, 0.0, 0.0, 0.0], "v": [0.1, 0.2, 0.3], "omega": [1.0, 2.0, 3.0],
            "a": [0.0] * 3, "alpha": [0.0] * 3, "v_world": [0.0] * 3, "a_world": [0.0] * 3, "sigma_v": [0.01] * 3,
            "sigma_omega": [0.01] * 3, "sigma_a": [0.1] * 3, "sigma_alpha": [0.1] * 3, "n": 5, "valid": True, "seq": 0, "window": 0.1}
    states = [State.from_message(dict(base, t=1.0 + k * 0.01, mode=mode, omega=[k, 0.0, 1.0 if mode == "causal" else 2.0]))
              for k in range(3) for mode in ("centered", "causal")]
    fox, rer = FoxgloveSink(port=None, mcap=tmp_path / "m.mcap"), RerunSink(rrd=tmp_path / "m.rrd")
    for s in states:
        fox.log(s)
        rer.log(s)
    fox.close()
    rer.close()
    with open(tmp_path / "m.mcap", "rb") as f:
        msgs = [(c.topic, json.loads(m.data) if c.topic != "/tf" else None) for _, c, m in make_reader(f).iter_messages()]
    per = Counter(t for t, _ in msgs)
    assert per["/tf"] == 3 and per["/posedot/b/omega"] == 3 and per["/posedot/b/causal/omega"] == 3
    assert [m["z"] for t, m in msgs if t == "/posedot/b/omega"] == [2.0] * 3 and [m["z"] for t, m in msgs if t == "/posedot/b/causal/omega"] == [1.0] * 3
    paths = {chunk.entity_path for chunk in RrdReader(tmp_path / "m.rrd").stream()}
    assert {"/plots/b/omega", "/plots/b/causal/omega", "/world/b"} <= paths and "/world/b/causal" not in paths
