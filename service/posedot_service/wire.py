"""Wire schema: pose messages in, state messages out (msgpack by default, JSON).

The pydantic models are the schema's documentation and the validator for
consumers; the hot path decodes with plain checks, which name the field at
fault the same way.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict

from posedot.client.records import decode, is_json
from posedot.errors import InvalidPose

from . import fastpack

MSGPACK = "application/msgpack"
JSON = "application/json"


class ImuMessage(BaseModel):
    accel: list[float]
    gyro: list[float]
    # the reading's stamp on the IMU's clock (the state's time less [imu.<body>] time_offset), in the
    # state's own time key (t: s, t_ns: ns); present only where time_offset is not 0
    t: float | None = None
    t_ns: int | None = None


class StateMessage(BaseModel):
    """One estimate, as published on <prefix>/<body>/state."""

    model_config = ConfigDict(extra="allow")
    body: str
    t: float | None = None
    t_ns: int | None = None
    p: list[float]
    q: list[float]
    v: list[float]
    omega: list[float]
    a: list[float]
    alpha: list[float]
    v_world: list[float]
    a_world: list[float]
    sigma_v: list[float]
    sigma_omega: list[float]
    sigma_a: list[float]
    sigma_alpha: list[float]
    n: int
    seq: int | None = None  # per body and mode, from 0 when the body appeared; absent from re-estimates
    valid: bool
    window: float | None  # NaN (msgpack) or None (JSON) with a window of window_samples
    mode: str
    imu: ImuMessage | None = None


def loads(payload: bytes, encoding: str) -> Any:
    """Decode a payload by its zenoh encoding: JSON when it says so, msgpack otherwise (posedot.client's decoder)."""
    try:
        return decode(payload, encoding)
    except ValueError as exc:
        raise InvalidPose("undecodable", str(exc)) from None


def dumps(obj: Any, encoding: str = MSGPACK) -> bytes:
    if is_json(encoding):
        return json.dumps(obj, allow_nan=False).encode()
    return msgpack.packb(obj, use_bin_type=True)


def _time_of(msg: dict, where: str):
    if "t_ns" in msg:
        t = msg["t_ns"]
        if isinstance(t, bool) or not isinstance(t, int):
            raise InvalidPose("time_type", f"{where}t_ns must be an integer number of nanoseconds, got {type(t).__name__}")
        return t
    if "t" in msg:
        t = msg["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise InvalidPose("time_type", f"{where}t must be a number of seconds, got {type(t).__name__}")
        return float(t)
    raise InvalidPose("missing_field", f"{where}needs t (seconds) or t_ns (nanoseconds)")


_NUMBER = (int, float)


def _vector(msg: dict, name: str, size: int, where: str):
    v = msg.get(name)
    if not isinstance(v, (list, tuple)) or len(v) != size:
        raise InvalidPose("missing_field" if v is None else "shape", f"{where}{name} must be a list of {size} numbers")
    for x in v:
        if type(x) not in _NUMBER and (isinstance(x, bool) or not isinstance(x, _NUMBER)):
            raise InvalidPose("type", f"{where}{name} must hold numbers, got {type(x).__name__}")
    return v


def decode_poses(obj: Any) -> list[tuple]:
    """A decoded pose or batch message -> [(t, p, q, valid)] in message order.

    Raises InvalidPose for a malformed message; value checks (finite, unit
    quaternion, increasing time) are the estimator's.
    """
    if not isinstance(obj, dict):
        raise InvalidPose("type", f"message must be a map, got {type(obj).__name__}")
    key = "t_ns" if "t_ns" in obj else "t"
    if isinstance(obj.get(key), (list, tuple)):  # batch, column by column
        ts = obj[key]
        n = len(ts)
        ps, qs = obj.get("p"), obj.get("q")
        valid = obj.get("valid", [True] * n)
        for name, col in (("p", ps), ("q", qs), ("valid", valid)):
            if not isinstance(col, (list, tuple)) or len(col) != n:
                raise InvalidPose("shape", f"batch: {name} must be a list as long as {key} ({n})")
        out = []
        for k in range(n):
            out.append(_one({key: ts[k], "p": ps[k], "q": qs[k], "valid": valid[k]}, f"batch item {k}: "))
        return out
    return [_one(obj, "")]


def _one(msg: dict, where: str) -> tuple:
    t = _time_of(msg, where)
    valid = msg.get("valid", True)
    if not isinstance(valid, bool):
        raise InvalidPose("type", f"{where}valid must be true or false")
    if not valid:
        return t, None, None, False
    return t, _vector(msg, "p", 3, where), _vector(msg, "q", 4, where), True


def input_seq(obj: Any, n: int) -> list[int]:
    """The bridge's sequence numbers of a message's n poses, -1 where none was sent: a batch's "seq" is a list, one per
    pose; a single pose's or a frame's is one integer (a frame's holds for every body in it)."""
    seq = obj.get("seq") if isinstance(obj, dict) else None
    if seq is None:
        return [-1] * n
    batch = isinstance(obj.get("t_ns" if "t_ns" in obj else "t"), (list, tuple))
    items = seq if batch else [seq] * n
    if not isinstance(items, (list, tuple)) or len(items) != n or not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**63 for v in items):
        raise InvalidPose("type", f"seq must be a non-negative integer{' per pose' if batch else ''}, got {seq!r}")
    return list(items)


def decode_frame(obj: Any) -> tuple[Any, list[tuple]]:
    """A decoded frame message -> (t, [(body, p, q, valid)])."""
    if not isinstance(obj, dict):
        raise InvalidPose("type", f"frame must be a map, got {type(obj).__name__}")
    t = _time_of(obj, "frame: ")
    bodies = obj.get("bodies")
    if not isinstance(bodies, dict):
        raise InvalidPose("missing_field", "frame: bodies must be a map of body name to {p, q}")
    out = []
    for name, msg in bodies.items():
        if not isinstance(name, str) or not isinstance(msg, dict):
            raise InvalidPose("type", f"frame: body {name!r} must map a name to {{p, q}}")
        valid = msg.get("valid", True)
        if valid is False:
            out.append((name, None, None, False))
        else:
            out.append((name, _vector(msg, "p", 3, f"frame body {name}: "), _vector(msg, "q", 4, f"frame body {name}: "), True))
    return t, out


_STATE_FIELDS = ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")


def _imu_stamped(imu) -> bool:
    """Whether the imu block carries its own stamp: a reading on a clock offset from the mocap's."""
    return imu is not None and imu.time_offset != 0


def state_dicts(body: str, est, imu=None, json_safe: bool = False, seq=None) -> list[dict]:
    """Every row of Estimates as a state message (NaN becomes null when json_safe); seq[k], if given, is row k's."""
    cols = [getattr(est, f) for f in _STATE_FIELDS]
    if imu is not None:
        cols += [imu.accel, imu.gyro]
    table = np.concatenate(cols, axis=1).tolist()  # one conversion for the whole batch
    widths = [c.shape[1] for c in cols]
    edges = np.concatenate([[0], np.cumsum(widths)]).tolist()
    names = list(_STATE_FIELDS)
    tkey = "t_ns" if est.t.dtype.kind in "iu" else "t"
    ts, ns, valid = est.t.tolist(), est.n.tolist(), est.valid.tolist()
    imu_ts = imu.t.tolist() if _imu_stamped(imu) else None
    out = []
    for i, row in enumerate(table):
        if json_safe:
            row = [x if math.isfinite(x) else None for x in row]
        msg = {tkey: ts[i]}
        for k, name in enumerate(names):
            msg[name] = row[edges[k] : edges[k + 1]]
        msg["n"] = ns[i]
        if seq is not None:
            msg["seq"] = int(seq[i])
        msg["valid"] = valid[i]
        msg["window"] = est.window if (math.isfinite(est.window) or not json_safe) else None  # NaN: a sample window
        msg["mode"] = est.mode
        if imu is not None:
            msg["imu"] = {"accel": row[edges[-3] : edges[-2]], "gyro": row[edges[-2] : edges[-1]]}
            if imu_ts is not None:
                msg["imu"][tkey] = imu_ts[i]
        msg["body"] = body
        out.append(msg)
    return out


def _key(name: str) -> bytes:
    raw = name.encode()
    return bytes([0xA0 | len(raw)]) + raw


def _str(value: str) -> bytes:
    raw = value.encode()
    if len(raw) < 32:
        return bytes([0xA0 | len(raw)]) + raw
    if len(raw) < 256:
        return bytes([0xD9, len(raw)]) + raw
    return bytes([0xDA]) + len(raw).to_bytes(2, "big") + raw


_LAYOUTS: dict = {}


def body_entry(body: str) -> bytes:
    """The msgpack bytes of a state message's last entry, "body": <name>."""
    return _key("body") + _str(body)


def _layout(ns: bool, mode: str, with_imu: bool, with_seq: bool = False, imu_stamped: bool = False):
    """A state message's bytes, less its last entry (body), with blanks for the numbers.

    Returns (template, float offsets, int offsets, valid offset). The body
    comes last so that every body shares one layout. imu_stamped: the imu
    block ends with its own time (t or t_ns, as the state's).
    """
    key = (ns, mode, with_imu, with_seq, imu_stamped)
    if key in _LAYOUTS:
        return _LAYOUTS[key]
    parts: list[bytes] = []
    floats: list[int] = []
    ints: list[int] = []
    size = 0

    def add(b: bytes):
        nonlocal size
        parts.append(b)
        size += len(b)

    def add_float():
        add(b"\xcb")
        floats.append(size)
        add(b"\x00" * 8)

    def add_int():
        add(b"\xd3")
        ints.append(size)
        add(b"\x00" * 8)

    entries = 18 + (1 if with_imu else 0) + (1 if with_seq else 0)
    add(b"\xde" + entries.to_bytes(2, "big"))
    add(_key("t_ns" if ns else "t"))
    add_int() if ns else add_float()
    for name in _STATE_FIELDS:
        add(_key(name))
        width = 4 if name == "q" else 3
        add(bytes([0x90 | width]))
        for _ in range(width):
            add_float()
    add(_key("n"))
    add_int()
    if with_seq:
        add(_key("seq"))
        add_int()
    add(_key("valid"))
    valid_at = size
    add(b"\xc3")
    add(_key("window"))
    add_float()
    add(_key("mode") + _str(mode))
    if with_imu:
        add(_key("imu") + (b"\x83" if imu_stamped else b"\x82"))
        for name in ("accel", "gyro"):
            add(_key(name) + b"\x93")
            for _ in range(3):
                add_float()
        if imu_stamped:
            add(_key("t_ns" if ns else "t"))
            add_int() if ns else add_float()
    out = (np.frombuffer(b"".join(parts), dtype=np.uint8), np.array(floats, np.int64), np.array(ints, np.int64), valid_at)
    _LAYOUTS[key] = out
    return out



def _state_numbers(est, imu, seq):
    m = len(est)
    ns = est.t.dtype.kind in "iu"
    stamped = _imu_stamped(imu)
    layout = _layout(ns, est.mode, imu is not None, seq is not None, stamped)
    cols = [] if ns else [est.t[:, None].astype(np.float64)]
    cols += [getattr(est, f) for f in _STATE_FIELDS]
    cols.append(np.full((m, 1), est.window))
    if imu is not None:
        cols += [imu.accel, imu.gyro]
    if stamped and not ns:
        cols.append(imu.t[:, None].astype(np.float64))
    floats = np.concatenate(cols, axis=1)
    ints = ([est.t] if ns else []) + [est.n] + ([] if seq is None else [np.asarray(seq, np.int64)])
    ints = np.stack(ints + ([imu.t] if stamped and ns else []), axis=1)
    return layout, floats, ints


def pack_state_rows(est, imu=None, seq=None) -> np.ndarray:
    """(rows, bytes) uint8: each row's state message up to, not including, its body entry."""
    (template, f_off, i_off, valid_at), floats, ints = _state_numbers(est, imu, seq)
    return fastpack.pack_rows(template, f_off, i_off, valid_at, floats, ints, est.valid)


def pack_state_messages(est, order, slots, table, name_at, tail_at, imu=None, seq=None):
    """Frame entries and whole state messages of rows in order: see fastpack.pack_messages."""
    (template, f_off, i_off, valid_at), floats, ints = _state_numbers(est, imu, seq)
    return fastpack.pack_messages(template, f_off, i_off, valid_at, floats, ints, est.valid, order, slots, table, name_at, tail_at)


def pack_states_many(est, tails: list[bytes], imu=None, seq=None) -> list[bytes]:
    """Every row of Estimates as a msgpack state message, encoded for the whole batch at once.

    tails[k] is row k's body entry (body_entry(name)), so that rows of many
    bodies are encoded together. The same map as state_dicts() gives, in a
    fixed layout (float64 and int64 everywhere), so that numpy fills every
    message's numbers in a few passes.
    """
    m = len(est)
    if m == 0:
        return []
    buf = pack_state_rows(est, imu, seq)
    data = buf.tobytes()
    size = buf.shape[1]
    return [data[k * size : (k + 1) * size] + tails[k] for k in range(m)]


def name_bytes(name: str) -> bytes:
    """A body name as a msgpack str: a frame state message's key for that body."""
    return _str(name)


def frame_head(t, mode: str, count: int) -> bytes:
    """The bytes of a frame state message before its bodies' entries."""
    if isinstance(t, (int, np.integer)):
        head = _key("t_ns") + struct.pack(">Bq", 0xD3, int(t))
    else:
        head = _key("t") + struct.pack(">Bd", 0xCB, float(t))
    size = bytes([0x80 | count]) if count < 16 else b"\xde" + count.to_bytes(2, "big") if count < 65536 else b"\xdf" + count.to_bytes(4, "big")
    return b"\x83" + head + _key("mode") + _str(mode) + _key("bodies") + size
