"""Wire codecs: the batch msgpack encoder against the plain one, and the pose decoders."""

import json
import math

import msgpack
import numpy as np
import pytest

import posedot
from posedot.errors import InvalidPose
from posedot.synthetic import jittered_times, truth
from posedot_service import wire

from helpers import pack_states


def _same(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("ns", [False, True])
@pytest.mark.parametrize("with_imu", [False, True])
@pytest.mark.parametrize("body", ["d1", "a-body-name-longer-than-thirty-one-bytes"])
def test_pack_states_decodes_to_the_plain_state_messages(ns, with_imu, body):
    t = jittered_times(40, 100.0, seed=1)
    tr = truth(t)
    tt = (t * 1e9).astype(np.int64) + 1_700_000_000 * 10**9 if ns else t + 1.7e9
    est = posedot.estimate(tt, tr["p"], tr["q"], window=0.05, mode="causal")
    assert not est.valid.all()  # NaN rows are part of the check
    imu = posedot.VirtualImu((0.1, 0.0, 0.0)).measure(est) if with_imu else None
    packed = [msgpack.unpackb(b) for b in pack_states(body, est, imu)]
    plain = wire.state_dicts(body, est, imu)
    assert len(packed) == len(plain) == 40
    for a, b in zip(packed, plain):
        assert _same(a, b)
        wire.StateMessage.model_validate(a)


def test_decoders_name_the_field_at_fault():
    assert wire.decode_poses({"t": 1.0, "p": [0, 0, 0], "q": [1, 0, 0, 0]}) == [(1.0, [0, 0, 0], [1, 0, 0, 0], True)]
    assert wire.decode_poses({"t_ns": 5, "valid": False}) == [(5, None, None, False)]
    batch = wire.decode_poses({"t": [1.0, 2.0], "p": [[0, 0, 0]] * 2, "q": [[1, 0, 0, 0]] * 2})
    assert [b[0] for b in batch] == [1.0, 2.0]
    cases = [
        ({"p": [0, 0, 0]}, "missing_field", "needs t"),
        ({"t": True, "p": [0, 0, 0], "q": [1, 0, 0, 0]}, "time_type", "t must be"),
        ({"t_ns": 1.5, "p": [0, 0, 0], "q": [1, 0, 0, 0]}, "time_type", "t_ns must be an integer"),
        ({"t": 1.0, "p": [0, 0], "q": [1, 0, 0, 0]}, "shape", "p must be a list of 3"),
        ({"t": 1.0, "p": [0, "x", 0], "q": [1, 0, 0, 0]}, "type", "p must hold numbers"),
        ({"t": 1.0, "p": [0, 0, 0], "q": [1, 0, 0, 0], "valid": "yes"}, "type", "valid must be"),
        ({"t": [1.0, 2.0], "p": [[0, 0, 0]], "q": [[1, 0, 0, 0]] * 2}, "shape", "batch: p must be a list as long as t"),
        ([1, 2], "type", "must be a map"),
    ]
    for msg, reason, text in cases:
        with pytest.raises(InvalidPose) as exc:
            wire.decode_poses(msg)
        assert exc.value.reason == reason and text in str(exc.value)
    with pytest.raises(InvalidPose, match="not valid msgpack"):
        wire.loads(b"\xc1", "application/msgpack")
    with pytest.raises(InvalidPose, match="not valid JSON"):
        wire.loads(b"{", "application/json")
    t, entries = wire.decode_frame({"t": 3.0, "bodies": {"a": {"p": [0, 0, 0], "q": [1, 0, 0, 0]}, "b": {"valid": False}}})
    assert t == 3.0 and entries[1] == ("b", None, None, False)
    with pytest.raises(InvalidPose, match="frame body a: q must be a list of 4"):
        wire.decode_frame({"t": 3.0, "bodies": {"a": {"p": [0, 0, 0], "q": [1, 0, 0]}}})


@pytest.mark.parametrize("count", [0, 1, 15, 16, 17, 65535, 65536])
def test_frame_head_sizes_match_msgpack(count):
    """The bodies map's header at msgpack's size boundaries (fixmap < 16, map16 < 65536, map32)."""
    names = [wire.name_bytes(f"b{k}") for k in range(count)]
    states = [msgpack.packb(k) for k in range(count)]
    got = msgpack.unpackb(wire.frame_head(1.5, "causal", count) + b"".join(n + s for n, s in zip(names, states)))
    assert got == {"t": 1.5, "mode": "causal", "bodies": {f"b{k}": k for k in range(count)}}
    assert msgpack.unpackb(wire.frame_head(7, "causal", count) + b"".join(n + s for n, s in zip(names, states)))["t_ns"] == 7


def test_a_sample_window_state_says_so_in_both_encodings():
    t = np.arange(40) / 100.0
    est = posedot.estimate(t, np.zeros((40, 3)), np.tile([1.0, 0, 0, 0], (40, 1)), window_samples=7)
    as_json = wire.state_dicts("b", est, json_safe=True)
    assert all(m["window"] is None for m in as_json)
    json.dumps(as_json, allow_nan=False)  # strict JSON: no NaN anywhere
    as_msgpack = wire.state_dicts("b", est)
    assert all(math.isnan(m["window"]) for m in as_msgpack)
    assert all(math.isnan(msgpack.unpackb(b)["window"]) for b in pack_states("b", est))


def test_a_batch_without_valid_is_all_valid():
    t = [1.0, 1.01, 1.02]
    got = wire.decode_poses({"t": t, "p": [[0.0, 0.0, 0.0]] * 3, "q": [[1.0, 0.0, 0.0, 0.0]] * 3})
    assert [v for *_, v in got] == [True, True, True] and [g[0] for g in got] == t
