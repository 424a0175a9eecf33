"""posedot.client's records: any message a consumer may receive is a State or a ValueError naming the field, never another error."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot.client.records import Poses, State, decode, history

GOOD = {"body": "b", "t": 1.0, "p": [0, 0, 0], "q": [1, 0, 0, 0], "v": [0.0] * 3, "omega": [0.1, 0.2, 0.3], "a": [0.0] * 3,
        "alpha": [0.0] * 3, "v_world": [0.0] * 3, "a_world": [0.0] * 3, "sigma_v": [0.0] * 3, "sigma_omega": [0.0] * 3,
        "sigma_a": [0.0] * 3, "sigma_alpha": [0.0] * 3, "n": 3, "valid": True, "seq": 0, "window": 0.1, "mode": "causal"}
SCALARS = st.none() | st.booleans() | st.integers(-2**64, 2**64) | st.floats() | st.text(max_size=5) | st.binary(max_size=5)
VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=6), c, max_size=5), max_leaves=20)


def test_a_state_message_and_its_fields():
    s = State.from_message(dict(GOOD, window=None, imu={"accel": [0, 0, 9.8], "gyro": [None, 0, 0], "t": 0.5}))
    assert s.omega.tolist() == [0.1, 0.2, 0.3] and math.isnan(s.window) and s.imu.t == 0.5 and math.isnan(s.imu.gyro[0])
    assert State.from_message(dict(GOOD, t_ns=5, t=None)).t == 5
    for bad, field in (({"omega": ["1", 2, 3]}, "omega"), ({"q": [1, 0, 0]}, "'q'"), ({"valid": 1}, "valid"), ({"n": 2.5}, "'n'"),
                       ({"window": [0.1]}, "window"), ({"imu": [1]}, "imu"), ({"t": "1.0"}, "t_ns")):
        with pytest.raises(ValueError, match=field):
            State.from_message(dict(GOOD, **bad))


def test_times_of_two_kinds_are_an_error_not_truncated():
    """The first message's keys decided the kind of time for all: a float t beside a t_ns key, or after a t_ns message,
    became an integer (1.5 -> 1), or overflowed."""
    pose = {"p": [0.0, 0, 0], "q": [1.0, 0, 0, 0]}
    assert Poses.from_messages("b", [dict(pose, t_ns=None, t=1.5)]).t.tolist() == [1.5]
    assert Poses.from_messages("b", [dict(pose, t_ns=None, t=9.3e18)]).t.tolist() == [9.3e18]
    with pytest.raises(ValueError, match="mixes"):
        Poses.from_messages("b", [dict(pose, t_ns=5), dict(pose, t=1.5)])
    with pytest.raises(ValueError, match="outside int64"):
        Poses.from_messages("b", [dict(pose, t_ns=2**63)])
    assert Poses.from_messages("b", [dict(pose, t_ns=5), dict(pose, t_ns=6)]).t.dtype == np.int64
    states = [State.from_message(dict(GOOD, t_ns=5, t=None)), State.from_message(dict(GOOD, t=1.5))]
    with pytest.raises(ValueError, match="mixes"):
        history("b", states, "causal")
    assert history("b", states[1:], "causal").t.tolist() == [1.5]


@settings(max_examples=1000, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted([*GOOD, "t_ns", "imu"])), VALUES, max_size=6), VALUES)
def test_any_message_is_a_state_or_a_value_error(changes, whole):
    for msg in (dict(GOOD, **changes), whole):
        try:
            State.from_message(msg)
        except ValueError:
            pass
    try:
        Poses.from_messages("b", [dict(GOOD, **changes)])
    except ValueError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=40))
def test_any_payload_decodes_or_is_a_value_error(raw):
    for encoding in ("application/msgpack", "application/json"):
        try:
            decode(raw, encoding)
        except ValueError:
            pass
    assert decode(msgpack.packb(GOOD), "application/msgpack") == GOOD
