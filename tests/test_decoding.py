"""The service's decoder, bodies and query parsing on their own: no zenoh session.

Every hostile sample costs itself one counted refusal, makes no body, and changes nothing else.
"""

import json
from collections import defaultdict

import msgpack
import numpy as np
import pytest

from posedot_service.bodies import Bodies, name_problem
from posedot_service.config import load_settings
from posedot_service.decoder import FRAME, POSE, Decoder
from posedot_service.logs import RateLimitedLog
from posedot_service.query_options import QueryOptions

MP, JS = "application/msgpack", "application/json"
GOOD = {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0]}


def parts(**env):
    settings = load_settings(env={f"POSEDOT_{k}": v for k, v in env.items()})
    counters = defaultdict(int)
    made = []
    bodies = Bodies(settings, counters, RateLimitedLog(1000.0), made.append)
    return Decoder(settings, bodies, counters, RateLimitedLog(1000.0)), bodies, counters, made


def item(payload, key="mocap/b/pose", kind=POSE, encoding=MP):
    if not isinstance(payload, bytes):
        payload = msgpack.packb(payload) if encoding == MP else json.dumps(payload).encode()
    return (kind, key, payload, encoding, 0.0)


def rows(chunks):
    return sum(len(c[0]) for ns in (False, True) for c in chunks[ns])


@pytest.mark.parametrize("name", ["", "$*", "x?y", "a//b", "*", "**", "a#b", "tab\there", "x" * 129])
def test_a_name_that_is_not_one_key_chunk_is_refused(name):
    assert name_problem(name, 128) is not None
    for encoding in (MP, JS):  # msgpack frames take the compiled path, JSON the generic one
        decoder, bodies, counters, made = parts()
        frame = {"t": 1.0, "bodies": {name: GOOD, "ok": GOOD}}
        chunks = decoder.decode([item(frame, "mocap/frame", FRAME, encoding)])
        assert list(bodies.tracks) == ["ok"] and [t.name for t in made] == ["ok"]
        assert counters["invalid_body_name"] == 1 and rows(chunks) == 1


@pytest.mark.parametrize("key", ["mocap/**/pose", "mocap/$*/pose", "mocap/a?b/pose"])
def test_a_key_whose_body_chunk_is_not_a_name_makes_no_body(key):
    decoder, bodies, counters, _ = parts()
    for encoding in (MP, JS):
        chunks = decoder.decode([item({"t": 1.0, **GOOD}, key, encoding=encoding)])
        assert rows(chunks) == 0
    assert not bodies.tracks and counters["invalid_body_name"] == 2


HOSTILE_JSON = [
    b'{"t_ns": 1000000000000000000000000000000, "p": [0, 0, 0], "q": [1, 0, 0, 0]}',  # past int64
    b'{"t": 1' + b"0" * 400 + b', "p": [0, 0, 0], "q": [1, 0, 0, 0]}',  # an integer past float
    b'{"t": 1e400, "p": [0, 0, 0], "q": [1, 0, 0, 0]}',  # inf
    b'{"t_ns": -9223372036854775808, "p": [0, 0, 0], "q": [1, 0, 0, 0]}',  # int64's end
    b'{"t": NaN, "p": [0, 0, 0], "q": [1, 0, 0, 0]}',
    b'{"t": 1.0, "p": [0, 0, 0], "q": [0, 0, 0, 0]}',  # zero quaternion
    b"[" * 100_000 + b"]" * 100_000,  # nesting past the parser's recursion
    b'{"t": 1.0, "p": "abc", "q": [1, 0, 0, 0]}',
    b"\xff\xfe garbage",
]


@pytest.mark.parametrize("payload", HOSTILE_JSON, ids=range(len(HOSTILE_JSON)))
def test_hostile_payloads_of_a_new_key_cost_one_count_and_make_no_body(payload):
    decoder, bodies, counters, _ = parts()
    chunks = decoder.decode([item(payload, "mocap/new/pose", encoding=JS)])
    assert rows(chunks) == 0 and not bodies.tracks
    assert sum(counters.values()) == 1, dict(counters)


@pytest.mark.parametrize("payload", HOSTILE_JSON, ids=range(len(HOSTILE_JSON)))
def test_hostile_payloads_of_a_known_body_are_counted_on_it_and_the_next_pose_goes_through(payload):
    decoder, bodies, counters, _ = parts()
    decoder.decode([item({"t": 0.5, **GOOD}, "mocap/known/pose")])
    track = bodies.tracks["known"]
    chunks = decoder.decode([item(payload, "mocap/known/pose", encoding=JS), item({"t": 2.0, **GOOD}, "mocap/known/pose")])
    assert rows(chunks) + sum(track.rejected.values()) == 2  # refused here, or later by the estimator
    assert not counters or set(counters) <= {"invalid_body_name"}
    assert bodies.received[track.slot] == 3
    assert rows(chunks) >= 1  # the good pose after it


def test_decoded_poses_keep_int64_ns_exactly_and_float_seconds():
    decoder, bodies, _, _ = parts()
    t_ns = 1_700_000_000_123_456_789
    chunks = decoder.decode([item({"t_ns": t_ns, **GOOD}, "mocap/a/pose"), item({"t": 1.25, **GOOD}, "mocap/b/pose")])
    (slots, t, _, _, _), = chunks[True]
    assert t.dtype == np.int64 and t.tolist() == [t_ns]
    (_, t, _, _, _), = chunks[False]
    assert t.tolist() == [1.25]


def test_query_options_name_the_limit_they_break():
    settings = load_settings(env={})
    with pytest.raises(ValueError, match="max_reestimate_window of 10 s"):
        QueryOptions.parse({"window": "1e9"}, settings)
    with pytest.raises(ValueError, match="over the server's cap of 10000"):
        QueryOptions.parse({"limit": "10001"}, settings)
    with pytest.raises(ValueError, match="not a positive number of seconds"):
        QueryOptions.parse({"window": "nan"}, settings)
    with pytest.raises(ValueError, match="expected centered or causal"):
        QueryOptions.parse({"mode": "sideways"}, settings)
    opts = QueryOptions.parse({"window": "0.05", "limit": "3"}, settings)
    assert (opts.window, opts.limit, opts.window_samples) == (0.05, 3, None)


def test_the_log_writes_at_most_its_rate_and_says_what_it_held_back(caplog):
    log = RateLimitedLog(rate=5.0)
    with caplog.at_level("WARNING", logger="posedot.service"):
        for k in range(10_000):
            log.warning(f"mocap/key{k}/pose", "malformed", "bad")
    assert log.written <= 6 and log.suppressed >= 9_994 and log.written + log.suppressed == 10_000
    assert len(caplog.records) == log.written
