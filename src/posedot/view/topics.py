"""What a viewer gets of one state: per body a plottable topic per quantity, with its σ, and the pose as a transform.

Topics (for body b): /posedot/b/v, omega, a, alpha (body frame), v_world, a_world (world frame), and
/posedot/b/imu where the service measures a virtual IMU; each a JSON message
{timestamp: {sec, nsec}, x, y, z, sigma_x, sigma_y, sigma_z, valid} ({accel: {x, y, z}, gyro: {...}} for imu).
The pose goes on /tf as a FrameTransform from "world" to b. NaN is null: JSON has no NaN. With two
modes, the states of the mode seen first go on these topics and the other's under /posedot/b/<mode>/.
"""

from __future__ import annotations

import math
import time

from posedot.client import State

QUANTITIES = {  # topic suffix: (state field, its σ field or None)
    "v": ("v", "sigma_v"), "omega": ("omega", "sigma_omega"), "a": ("a", "sigma_a"), "alpha": ("alpha", "sigma_alpha"),
    "v_world": ("v_world", None), "a_world": ("a_world", None),
}
WORLD = "world"
TF_TOPIC = "/tf"

_XYZ = {"type": "object", "properties": {k: {"type": ["number", "null"]} for k in "xyz"}}
_TIMESTAMP = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
VECTOR_SCHEMA = {
    "type": "object", "title": "posedot.Vector3WithSigma",
    "properties": {"timestamp": _TIMESTAMP, "valid": {"type": "boolean"},
                   **{k: {"type": ["number", "null"]} for k in ("x", "y", "z", "sigma_x", "sigma_y", "sigma_z")}},
}
IMU_SCHEMA = {"type": "object", "title": "posedot.VirtualImu",
              "properties": {"timestamp": _TIMESTAMP, "valid": {"type": "boolean"}, "accel": _XYZ, "gyro": _XYZ}}


def topic(body: str, quantity: str, mode: str | None = None) -> str:
    """/posedot/<body>/<quantity>; a second estimator's states (a service with two modes) under /posedot/<body>/<mode>/."""
    return f"/posedot/{body}/{quantity}" if mode is None else f"/posedot/{body}/{mode}/{quantity}"


def log_time_ns(state: State) -> int:
    """The state's own time in ns, the viewers' timeline; the wall clock for a time before the epoch (MCAP's times are unsigned)."""
    ns = state.t if isinstance(state.t, int) else round(state.t * 1e9)
    return ns if ns >= 0 else time.time_ns()


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(x: float):
    return float(x) if math.isfinite(x) else None


def _xyz(vec) -> dict:
    return {"x": _num(vec[0]), "y": _num(vec[1]), "z": _num(vec[2])}


def vector_messages(state: State, ns: int) -> dict[str, dict]:
    """{quantity: JSON message} for every quantity of QUANTITIES, and imu where the state has it."""
    out = {}
    ts = stamp(ns)
    for name, (field, sigma) in QUANTITIES.items():
        msg = {"timestamp": ts, "valid": state.valid, **_xyz(getattr(state, field))}
        if sigma is not None:
            s = getattr(state, sigma)
            msg.update(sigma_x=_num(s[0]), sigma_y=_num(s[1]), sigma_z=_num(s[2]))
        out[name] = msg
    if state.imu is not None:
        out["imu"] = {"timestamp": ts, "valid": state.valid, "accel": _xyz(state.imu.accel), "gyro": _xyz(state.imu.gyro)}
    return out


def transform(state: State) -> tuple[list[float], list[float]] | None:
    """The pose as (translation xyz, rotation xyzw, Foxglove's order), or None if it is not finite."""
    p, q = state.p, state.q
    if not (all(math.isfinite(x) for x in p) and all(math.isfinite(x) for x in q)):
        return None
    return [float(x) for x in p], [float(q[1]), float(q[2]), float(q[3]), float(q[0])]
