"""Shared test helpers."""

from __future__ import annotations

import numpy as np

import posedot
from posedot import quaternion as quat

FIELDS = ("v", "omega", "a", "alpha", "v_world", "a_world")


def rel_err(ref: np.ndarray, got: np.ndarray) -> float:
    """max |got - ref| / max |ref| over the valid rows (the paper-exactness measure)."""
    scale = np.nanmax(np.abs(ref))
    return float(np.nanmax(np.abs(got - ref)) / scale)


def stream(t, p, q, chunk: int | None = None, **kw) -> posedot.Estimates:
    """Run a StreamingEstimator over the arrays, pose by pose or chunk by chunk."""
    s = posedot.StreamingEstimator(**kw)
    parts = []
    if chunk is None:
        for i in range(len(t)):
            up = s.push(t[i].item(), p[i], q[i])
            assert not up.rejected, up.rejected
            parts.append(up.estimates)
    else:
        for i in range(0, len(t), chunk):
            up = s.push_many([x.item() for x in t[i : i + chunk]], p[i : i + chunk], q[i : i + chunk])
            assert not up.rejected, up.rejected
            parts.append(up.estimates)
    parts.append(s.flush())
    return posedot.Estimates.concat(parts, s.window, s.mode, s.window_samples)


def noisy(tr: dict, sigma_p: float, sigma_deg: float, seed: int = 0, flip: float = 0.0):
    """Poses with white position noise and body-frame rotation-vector noise, signs flipped at random."""
    rng = np.random.default_rng(seed)
    n = len(tr["p"])
    p = tr["p"] + sigma_p * rng.standard_normal((n, 3))
    q = quat.multiply(tr["q"], quat.from_rotvec(np.deg2rad(sigma_deg) * rng.standard_normal((n, 3))))
    q = q * np.where(rng.random(n) < flip, -1.0, 1.0)[:, None]
    return p, q


def pack_states(body: str, est, imu=None) -> list[bytes]:
    """Every row of Estimates of one body as msgpack state messages (the reference the fast packers are held to)."""
    from posedot_service import wire

    return wire.pack_states_many(est, [wire.body_entry(body)] * len(est), imu)


def pack_frame_state(t, mode: str, names: list[bytes], states: list[bytes]) -> bytes:
    """{"t" or "t_ns": t, "mode": mode, "bodies": {name: state message}} in msgpack, assembled piece by piece.

    names[k] is wire.name_bytes() of the body whose message is states[k]; the service
    assembles the same bytes with fastpack.pack_messages.
    """
    from posedot_service import wire

    return wire.frame_head(t, mode, len(states)) + b"".join(name + state for name, state in zip(names, states))
