"""The compiled frame reader and state packer against the generic codecs in posedot_service.wire."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import posedot
from posedot.errors import InvalidPose
from posedot.synthetic import truth
from posedot_service import fastwire, wire

from helpers import pack_frame_state

number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),  # exact in float32 too: packed either way
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
)
vector = lambda n: st.lists(number, min_size=n, max_size=n)  # noqa: E731
canonical_body = st.one_of(
    st.fixed_dictionaries({"p": vector(3), "q": vector(4)}),
    st.fixed_dictionaries({"p": vector(3), "q": vector(4), "valid": st.just(True)}),
    st.fixed_dictionaries({"valid": st.just(False)}),
    st.fixed_dictionaries({"valid": st.just(False), "p": vector(3), "q": vector(4)}),
)
names = st.text(min_size=0, max_size=40)
canonical_time = st.one_of(
    st.fixed_dictionaries({"t": st.floats(allow_nan=False, width=32)}),
    st.fixed_dictionaries({"t": st.integers(min_value=-(2**63), max_value=2**63 - 1)}),
    st.fixed_dictionaries({"t_ns": st.integers(min_value=-(2**63), max_value=2**63 - 1)}),
)
canonical_frame = st.tuples(canonical_time, st.dictionaries(names, canonical_body, max_size=12)).map(
    lambda tb: {**tb[0], "bodies": tb[1]}
)
# anything a bridge might send: wrong types, extra keys, short vectors, both time keys
odd_value = st.one_of(number, st.none(), st.booleans(), st.text(max_size=3), st.lists(number, max_size=5), st.binary(max_size=3))
odd_body = st.one_of(canonical_body, st.dictionaries(st.sampled_from(["p", "q", "valid", "x"]), odd_value, max_size=4), odd_value)
odd_frame = st.dictionaries(
    st.sampled_from(["t", "t_ns", "bodies", "seq", "extra"]),
    st.one_of(odd_value, st.dictionaries(names, odd_body, max_size=4)),
    max_size=4,
)


def _generic(payload: bytes):
    try:
        obj = wire.loads(payload, wire.MSGPACK)
        t, found = wire.decode_frame(obj)
        seq = wire.input_seq(obj, 1)[0]
    except InvalidPose as exc:
        return exc
    return t, found, seq


def _same_number(a, b) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _assert_same(fast, generic):
    assert not isinstance(generic, InvalidPose), f"fast path accepted what the generic one refuses: {generic}"
    t, key, P, Q, valid, seq = fast
    gt, found, gseq = generic
    assert type(t) is type(gt) and t == gt and seq == gseq
    assert fastwire.split_names(key) == [name for name, *_ in found]
    assert valid.tolist() == [v for *_, v in found]
    for i, (_, p, q, v) in enumerate(found):
        if v:
            assert all(_same_number(a, float(b)) for a, b in zip(P[i], p))
            assert all(_same_number(a, float(b)) for a, b in zip(Q[i], q))


@settings(max_examples=300, deadline=None)
@given(canonical_frame, st.booleans())
def test_canonical_frames_take_the_fast_path_and_read_as_the_generic_decoder(frame, single):
    payload = msgpack.packb(frame, use_single_float=single)  # float32 or float64 on the wire
    fast = fastwire.parse_frame(payload)
    assert fast is not None
    _assert_same(fast, _generic(payload))


@settings(max_examples=500, deadline=None)
@given(odd_frame, st.booleans())
def test_any_frame_is_either_declined_or_read_as_the_generic_decoder(frame, single):
    payload = msgpack.packb(frame, use_bin_type=True, use_single_float=single)
    fast = fastwire.parse_frame(payload)
    if fast is not None:
        _assert_same(fast, _generic(payload))


def test_truncated_or_padded_frames_are_declined():
    payload = msgpack.packb({"t": 1.5, "bodies": {"a": {"p": [1.0, 2.0, 3.0], "q": [1.0, 0.0, 0.0, 0.0]}, "b": {"valid": False}}})
    assert fastwire.parse_frame(payload) is not None
    for k in range(len(payload)):
        assert fastwire.parse_frame(payload[:k]) is None
    assert fastwire.parse_frame(payload + b"\x00") is None


def test_names_key_tells_body_lists_apart():
    a = fastwire.parse_frame(msgpack.packb({"t": 0.0, "bodies": {"ab": {"valid": False}, "c": {"valid": False}}}))[1]
    b = fastwire.parse_frame(msgpack.packb({"t": 0.0, "bodies": {"a": {"valid": False}, "bc": {"valid": False}}}))[1]
    assert a != b and fastwire.split_names(a) == ["ab", "c"] and fastwire.split_names(b) == ["a", "bc"]


@pytest.mark.parametrize("ns", [False, True])
@pytest.mark.parametrize("with_imu", [False, True])
def test_packed_state_messages_equal_the_reference_dicts(ns, with_imu):
    t = np.arange(120) / 100.0
    m = truth(t)
    keys = (t * 1e9).astype(np.int64) + 10**18 if ns else t + 1e9
    est = posedot.estimate(keys, m["p"], m["q"], window=0.1)
    imu = posedot.VirtualImu([0.1, 0.0, 0.0]).measure(est) if with_imu else None
    ref = wire.state_dicts("body-1", est, imu)
    got = [msgpack.unpackb(x) for x in wire.pack_states_many(est, [wire.body_entry("body-1")] * len(est), imu)]
    assert repr(got) == repr(ref)  # repr: NaN equals NaN, and float64 survives exactly
    imu5 = None if imu is None else type(imu)(imu.accel[5:6], imu.gyro[5:6])
    states5 = wire.pack_states_many(est.take(slice(5, 6)), [wire.body_entry("body-1")], imu5)
    frame = msgpack.unpackb(pack_frame_state(est.t[5].item(), est.mode, [wire.name_bytes("body-1")], states5))
    assert repr(frame["bodies"]["body-1"]) == repr(ref[5]) and frame[("t_ns" if ns else "t")] == est.t[5].item()


canonical_pose = st.tuples(canonical_time, canonical_body).map(lambda tb: {**tb[0], **tb[1]})
odd_pose = st.dictionaries(st.sampled_from(["t", "t_ns", "p", "q", "valid", "seq", "x"]), st.one_of(odd_value, st.integers(-3, 2**64 - 1)), max_size=5)


def _generic_pose(payload: bytes):
    try:
        obj = wire.loads(payload, wire.MSGPACK)
        poses = wire.decode_poses(obj)
        return [(*pose, seq) for pose, seq in zip(poses, wire.input_seq(obj, len(poses)))]
    except InvalidPose as exc:
        return exc


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.one_of(canonical_pose, odd_pose), st.booleans()), min_size=1, max_size=8))
def test_pose_messages_read_in_one_pass_as_the_generic_decoder_reads_each(messages):
    payloads = [msgpack.packb(m, use_bin_type=True, use_single_float=single) for m, single in messages]
    ok, ns, t_f, t_i, P, Q, valid, seq = fastwire.parse_poses(payloads)
    for i, payload in enumerate(payloads):
        generic = _generic_pose(payload)
        if not ok[i]:
            continue
        assert not isinstance(generic, InvalidPose) and len(generic) == 1, generic
        t, p, q, v, s = generic[0]
        assert seq[i] == s
        assert (int(t_i[i]) if ns[i] else float(t_f[i])) == t and type(t) is (int if ns[i] else float)
        assert bool(valid[i]) == v
        if v:
            assert all(_same_number(a, float(b)) for a, b in zip(P[i], p))
            assert all(_same_number(a, float(b)) for a, b in zip(Q[i], q))


@settings(max_examples=200, deadline=None)
@given(st.lists(canonical_pose, min_size=1, max_size=5))
def test_plain_pose_messages_take_the_fast_path(messages):
    assert fastwire.parse_poses([msgpack.packb(m) for m in messages])[0].all()


def test_a_truncated_pose_message_is_declined_and_spares_its_neighbours():
    good = msgpack.packb({"t": 1.0, "p": [1.0, 2.0, 3.0], "q": [1.0, 0.0, 0.0, 0.0]})
    for k in range(len(good)):
        ok = fastwire.parse_poses([good, good[:k], good])[0]
        assert ok.tolist() == [True, False, True]


@pytest.mark.parametrize(
    "bodies",
    [
        {5: {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0]}},  # a name that is not a string
        {"a": {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0], "ready": False}},  # another five-letter key, a bool
        {"a": {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0], "valid": 1}},  # valid that is not a bool
    ],
    ids=["int name", "extra five-letter bool", "valid not a bool"],
)
def test_frames_the_fast_path_must_not_misread(bodies):
    """Declined, or read exactly as the generic decoder reads them (which then decides)."""
    payload = msgpack.packb({"t": 1.0, "bodies": bodies})
    fast = fastwire.parse_frame(payload)
    generic = _generic(payload)
    if fast is not None:
        _assert_same(fast, generic)
    if isinstance(generic, InvalidPose) or any(not isinstance(k, str) for k in bodies):
        assert fast is None


def test_packing_refuses_a_copy_past_its_buffers():
    """The packer copies bytes with a raw memcpy: a name table entry past the table raises, it never writes past."""
    from posedot_service import fastpack

    template = np.zeros(8, np.uint8)
    table = np.frombuffer(b"\xa1b\xa4body\xa1b", np.uint8).copy()
    name_at, tail_at = np.array([[0, 2]], np.int64), np.array([[2, 7]], np.int64)
    args = (template, np.zeros(0, np.int64), np.zeros(0, np.int64), 0, np.zeros((1, 0)), np.zeros((1, 0), np.int64),
            np.ones(1, bool), np.zeros(1, np.int64), np.zeros(1, np.int64), table)
    flat, at = fastpack.pack_messages(*args, name_at, tail_at)
    assert flat.tobytes() == b"\xa1b" + b"\xc3" + bytes(7) + b"\xa4body\xa1b" and at[0].tolist() == [0, 2, 17]
    with pytest.raises(IndexError):
        fastpack.pack_messages(*args, name_at, np.array([[2, 70]], np.int64))  # a tail 63 bytes past the table
