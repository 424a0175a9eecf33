"""Wire schema: pose messages in, state messages out (msgpack by default, JSON).

The pydantic models are the schema's documentation and the validator for
consumers; the hot path decodes with plain checks, which name the field at
fault the same way.
"""

from __future__ import annotations

import json
import math
from typing import Any

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict

from .errors import InvalidPose

MSGPACK = "application/msgpack"
JSON = "application/json"


class PoseMessage(BaseModel):
    """One pose: t (float s) or t_ns (int ns), p [x, y, z], q [w, x, y, z]; valid false = tracking lost."""

    model_config = ConfigDict(extra="allow")
    t: float | None = None
    t_ns: int | None = None
    p: list[float] | None = None
    q: list[float] | None = None
    valid: bool = True


class FrameMessage(BaseModel):
    """Many bodies at one time: {"t": ..., "bodies": {"<name>": {"p": ..., "q": ...}}}."""

    model_config = ConfigDict(extra="allow")
    t: float | None = None
    t_ns: int | None = None
    bodies: dict[str, PoseMessage]


class ImuMessage(BaseModel):
    accel: list[float]
    gyro: list[float]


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
    valid: bool
    window: float
    mode: str
    imu: ImuMessage | None = None


def is_json(encoding: str) -> bool:
    return encoding.startswith(("application/json", "text/json"))


def loads(payload: bytes, encoding: str) -> Any:
    """Decode a payload by its zenoh encoding: JSON when it says so, msgpack otherwise."""
    try:
        if is_json(encoding):
            return json.loads(payload)
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is the payload's fault
        kind = "JSON" if is_json(encoding) else "msgpack"
        raise InvalidPose("undecodable", f"payload is not valid {kind} ({type(exc).__name__}: {exc})") from None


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


def _vector(msg: dict, name: str, size: int, where: str):
    v = msg.get(name)
    if not isinstance(v, (list, tuple)) or len(v) != size:
        raise InvalidPose("missing_field" if v is None else "shape", f"{where}{name} must be a list of {size} numbers")
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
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


def _finite_list(a: np.ndarray) -> list:
    return [None if not math.isfinite(x) else x for x in a.tolist()]


def state_dict(body: str, est, i: int, imu=None, json_safe: bool = False) -> dict:
    """Row i of Estimates as a state message (NaN becomes null when json_safe)."""
    conv = _finite_list if json_safe else (lambda a: a.tolist())
    t = est.t[i].item()
    out = {
        "body": body,
        ("t_ns" if isinstance(t, int) else "t"): t,
        "p": conv(est.p[i]),
        "q": conv(est.q[i]),
        "v": conv(est.v[i]),
        "omega": conv(est.omega[i]),
        "a": conv(est.a[i]),
        "alpha": conv(est.alpha[i]),
        "v_world": conv(est.v_world[i]),
        "a_world": conv(est.a_world[i]),
        "sigma_v": conv(est.sigma_v[i]),
        "sigma_omega": conv(est.sigma_omega[i]),
        "sigma_a": conv(est.sigma_a[i]),
        "sigma_alpha": conv(est.sigma_alpha[i]),
        "n": int(est.n[i]),
        "valid": bool(est.valid[i]),
        "window": est.window,
        "mode": est.mode,
    }
    if imu is not None:
        out["imu"] = {"accel": conv(imu.accel[i]), "gyro": conv(imu.gyro[i])}
    return out
