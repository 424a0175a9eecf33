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


def decode(payload: bytes, encoding: str) -> dict:
    """A message by its zenoh encoding: JSON when it says so, msgpack otherwise; ValueError if it is neither."""
    try:
        if encoding.startswith(("application/json", "text/json")):
            return json.loads(payload)
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is the payload's fault
        raise ValueError(f"undecodable {encoding or 'msgpack'} payload ({type(exc).__name__}: {exc})") from None


def _vector(msg: dict, name: str, width: int) -> np.ndarray:
    try:
        out = np.array([math.nan if x is None else x for x in msg[name]], dtype=float)
    except KeyError:
        raise ValueError(f"state message has no {name!r}") from None
    except (TypeError, ValueError):
        raise ValueError(f"state field {name!r} is not a list of numbers: {msg[name]!r}") from None
    if out.shape != (width,):
        raise ValueError(f"state field {name!r} has {out.size} numbers, expected {width}")
    return out


def _time(msg: dict, where: str) -> float | int:
    if "t_ns" in msg and isinstance(msg["t_ns"], int):
        return msg["t_ns"]
    if isinstance(msg.get("t"), (int, float)) and not isinstance(msg.get("t"), bool):
        return float(msg["t"])
    raise ValueError(f"{where} has neither a number t nor an integer t_ns")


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
        imu = None
        if isinstance(msg.get("imu"), dict):
            stamp = msg["imu"].get("t_ns", msg["imu"].get("t"))
            imu = Imu(_vector(msg["imu"], "accel", 3), _vector(msg["imu"], "gyro", 3), stamp)
        window = msg.get("window")
        return cls(body=msg["body"], t=_time(msg, "state message"), n=int(msg.get("n", 0)), valid=bool(msg.get("valid")),
                   seq=msg.get("seq"), window=math.nan if window is None else float(window), mode=str(msg.get("mode", "")),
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
    ns = bool(states) and isinstance(states[0].t, int)
    t = np.array([s.t for s in states], dtype=np.int64 if ns else float)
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
        ns = bool(messages) and "t_ns" in messages[0]
        t = np.array([_time(m, "pose reply") for m in messages], dtype=np.int64 if ns else float)
        valid = np.array([bool(m.get("valid", True)) for m in messages], dtype=bool)
        p, q = np.full((n, 3), np.nan), np.full((n, 4), np.nan)
        for i, m in enumerate(messages):
            if valid[i]:
                p[i], q[i] = m["p"], m["q"]
        return cls(body, t, p, q, valid)
