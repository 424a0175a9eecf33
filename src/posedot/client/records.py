"""Typed records of what a posedot service sends: one state, a body's history as Estimates, raw poses.

Fields and conventions are those of docs/protocol.md: SI units, Hamilton [w, x, y, z]
quaternions body -> world, body-frame v, omega, a, alpha; `t` exactly as the pose carried it
(float seconds, or int nanoseconds when the pose had `t_ns`). A null in a JSON message is NaN here.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import msgpack
import numpy as np

from posedot.batch import Estimates

VECTORS = ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")


def is_json(encoding: str) -> bool:
    return encoding.startswith(("application/json", "text/json"))


def decode(payload: bytes, encoding: str):
    """A payload by its zenoh encoding: JSON when it says so, msgpack otherwise; ValueError if it does not decode."""
    try:
        if is_json(encoding):
            return json.loads(payload)
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is the payload's fault
        kind = "JSON" if is_json(encoding) else "msgpack"
        raise ValueError(f"payload is not valid {kind} ({type(exc).__name__}: {exc})") from None


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _vector(msg: dict, name: str, width: int) -> np.ndarray:
    if name not in msg:
        raise ValueError(f"state message has no {name!r}")
    vec = msg[name]
    if not isinstance(vec, list) or len(vec) != width or not all(x is None or _is_number(x) for x in vec):
        raise ValueError(f"state field {name!r} is not a list of {width} numbers: {vec!r:.80}")
    try:
        return np.array([math.nan if x is None else x for x in vec], dtype=float)
    except OverflowError:
        raise ValueError(f"state field {name!r} holds a number past float range") from None


def _time(msg: dict, where: str) -> float | int:
    if "t_ns" in msg and isinstance(msg["t_ns"], int) and not isinstance(msg["t_ns"], bool):
        return msg["t_ns"]
    if _is_number(msg.get("t")):
        try:
            return float(msg["t"])
        except OverflowError:
            pass
    raise ValueError(f"{where} has neither a number t nor an integer t_ns")


def _times(values: list, where: str) -> np.ndarray:
    """The times as one array: all integer t_ns (int64) or all float t; a mix, or an integer past int64, is an error
    (the first message's kind would truncate the others' silently)."""
    ints = [isinstance(v, int) for v in values]
    if values and all(ints):
        try:
            return np.array(values, dtype=np.int64)
        except OverflowError:
            raise ValueError(f"{where}: a t_ns is outside int64") from None
    if any(ints):
        raise ValueError(f"{where} mixes integer t_ns and float t times")
    return np.array(values, dtype=float)


def _field(msg: dict, name: str, check, what: str, default=None):
    value = msg.get(name, default)
    if not check(value):
        raise ValueError(f"state field {name!r} is not {what}: {value!r:.80}")
    return value


@dataclass(frozen=True)
class Imu:
    """The virtual IMU's reading, in the IMU's frame; t: its stamp on the IMU's clock, where a time_offset is set."""

    accel: np.ndarray
    gyro: np.ndarray
    t: float | int | None = None


@dataclass(frozen=True, eq=False)
class State:
    """One estimate, as published on `<prefix>/<body>/state`. `message` is the decoded message itself."""

    body: str
    t: float | int
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    v_world: np.ndarray
    a_world: np.ndarray
    sigma_v: np.ndarray
    sigma_omega: np.ndarray
    sigma_a: np.ndarray
    sigma_alpha: np.ndarray
    n: int
    valid: bool
    seq: int | None
    window: float
    mode: str
    imu: Imu | None = None
    message: dict = field(default_factory=dict, repr=False)

    @property
    def seconds(self) -> float:
        """t in seconds (t_ns / 1e9 for a nanosecond stream)."""
        return self.t * 1e-9 if isinstance(self.t, int) else self.t

    @classmethod
    def from_message(cls, msg: dict) -> "State":
        """A state message's fields, checked; ValueError naming the first field at fault."""
        if not isinstance(msg, dict) or not isinstance(msg.get("body"), str):
            raise ValueError("a state message is a map with a string 'body'")
        vec = {name: _vector(msg, name, 4 if name == "q" else 3) for name in VECTORS}
        imu = msg.get("imu")
        if imu is not None:
            if not isinstance(imu, dict):
                raise ValueError(f"state field 'imu' is not a map: {imu!r:.80}")
            stamp = imu.get("t_ns", imu.get("t"))
            if stamp is not None and not _is_number(stamp):
                raise ValueError(f"state field 'imu' has a time that is not a number: {stamp!r:.80}")
            imu = Imu(_vector(imu, "accel", 3), _vector(imu, "gyro", 3), stamp)
        window = _field(msg, "window", lambda x: x is None or _is_number(x), "a number")
        return cls(body=msg["body"], t=_time(msg, "state message"), n=_field(msg, "n", lambda x: isinstance(x, int) and not isinstance(x, bool), "an integer", 0),
                   valid=_field(msg, "valid", lambda x: isinstance(x, bool), "true or false"),
                   seq=_field(msg, "seq", lambda x: x is None or (isinstance(x, int) and not isinstance(x, bool)), "an integer"),
                   window=math.nan if window is None else float(window), mode=_field(msg, "mode", lambda x: isinstance(x, str), "text", ""),
                   imu=imu, message=msg, **vec)


@dataclass
class History(Estimates):
    """A body's states over a range: posedot.Estimates (one row per state, in time order), with what a state adds.

    seq is each state's number (-1 where a re-estimate has none); imu_* are None when the
    service has no [imu.<body>] for the body.
    """

    body: str = ""
    seq: np.ndarray | None = None
    imu_accel: np.ndarray | None = None
    imu_gyro: np.ndarray | None = None


def history(body: str, states: list[State], mode: str, method: str = "window", window_samples: int = 0) -> History:
    """The states (sorted by time, one per time) as one body's History; an empty one when there are none."""
    t = _times([s.t for s in states], f"{body}'s states")
    rows = {name: np.array([getattr(s, name) for s in states], dtype=float).reshape(len(states), 4 if name == "q" else 3)
            for name in VECTORS}
    with_imu = bool(states) and all(s.imu is not None for s in states)
    window = states[0].window if states else math.nan
    return History(
        t=t, n=np.array([s.n for s in states], dtype=np.int64), valid=np.array([s.valid for s in states], dtype=bool),
        window=window, mode=mode, window_samples=window_samples, method=method, body=body,
        seq=np.array([-1 if s.seq is None else s.seq for s in states], dtype=np.int64),
        imu_accel=np.array([s.imu.accel for s in states]) if with_imu else None,
        imu_gyro=np.array([s.imu.gyro for s in states]) if with_imu else None, **rows,
    )


@dataclass
class Poses:
    """A body's raw poses as the service retained them: t, p (n, 3), q (n, 4), valid (False: a dropout, p and q NaN)."""

    body: str
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_messages(cls, body: str, messages: list[dict]) -> "Poses":
        n = len(messages)
        if not all(isinstance(m, dict) for m in messages):
            raise ValueError("a pose reply is not a map")
        t = _times([_time(m, "pose reply") for m in messages], "a pose reply")
        valid = np.array([m.get("valid", True) is True for m in messages], dtype=bool)
        p, q = np.full((n, 3), np.nan), np.full((n, 4), np.nan)
        for i, m in enumerate(messages):
            if valid[i]:
                p[i], q[i] = _vector(m, "p", 3), _vector(m, "q", 4)
        return cls(body, t, p, q, valid)
