"""`posedot simulate`: a mocap bridge for demos, tests and benchmarks.

Publishes realistic rigid-body motion per the input contract, and the exact
truth on sim/<body>/truth.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import zenoh

from posedot import quaternion as quat
from posedot.synthetic import truth

from . import advanced, wire

_MSGPACK = zenoh.Encoding(wire.MSGPACK)


def body_names(n: int) -> list[str]:
    return [f"body{k:03d}" for k in range(n)]


def simulate(
    session: zenoh.Session,
    bodies: int = 3,
    rate: float = 200.0,
    duration: float | None = 10.0,
    noise_mm: float = 0.2,
    noise_deg: float = 0.1,
    dropout: float = 0.0,
    flip: float = 0.0,
    frames: bool = False,
    key: str = "mocap/{body}/pose",
    frame_key: str = "mocap/frame",
    with_truth: bool = True,
    seed: int = 0,
    realtime: bool = True,
    t0: float | None = None,
    echo: bool = False,
    advanced_pub: bool = False,
) -> int:
    """Publish `bodies` bodies at `rate` Hz for `duration` s (None: until interrupted). Returns poses sent."""
    rng = np.random.default_rng(seed)
    names = body_names(bodies)
    phase = rng.uniform(0, 100, bodies)
    speed = rng.uniform(0.5, 1.5, bodies)
    pubs = {b: advanced.publisher(session, key.replace("{body}", b), advanced_pub, encoding=_MSGPACK) for b in names} if not frames else {}
    truth_pubs = {b: session.declare_publisher(f"sim/{b}/truth", encoding=_MSGPACK) for b in names} if with_truth else {}
    frame_pub = advanced.publisher(session, frame_key, advanced_pub, encoding=_MSGPACK) if frames else None
    t_start = time.time() if t0 is None else t0
    wall0 = time.monotonic()
    chunk = max(1, int(rate // 10))  # compute a tenth of a second at a time
    sent = 0
    k = 0
    echo_state = _Echo(session) if echo else None
    try:
        while duration is None or k < duration * rate:
            m = chunk if duration is None else min(chunk, int(duration * rate) - k)
            t = t_start + (k + np.arange(m)) / rate
            per_body = []
            for j in range(bodies):
                tr = truth(t - t_start + phase[j], speed[j])
                p = tr["p"] + noise_mm * 1e-3 * rng.standard_normal((m, 3))
                q = quat.multiply(tr["q"], quat.from_rotvec(np.deg2rad(noise_deg) * rng.standard_normal((m, 3))))
                q *= np.where(rng.random(m) < flip, -1.0, 1.0)[:, None]
                lost = rng.random(m) < dropout
                per_body.append((tr, p, q, lost))
            for i in range(m):
                if realtime:
                    delay = wall0 + (k + i) / rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                ti = float(t[i])
                if frames:
                    msg = {"t": ti, "bodies": {}}
                    for j, b in enumerate(names):
                        tr, p, q, lost = per_body[j]
                        msg["bodies"][b] = {"valid": False} if lost[i] else {"p": p[i].tolist(), "q": q[i].tolist()}
                    frame_pub.put(wire.dumps(msg))
                else:
                    for j, b in enumerate(names):
                        tr, p, q, lost = per_body[j]
                        msg = {"t": ti, "valid": False} if lost[i] else {"t": ti, "p": p[i].tolist(), "q": q[i].tolist()}
                        pubs[b].put(wire.dumps(msg))
                sent += bodies
                for j, b in enumerate(names):
                    if with_truth:
                        tr = per_body[j][0]
                        truth_pubs[b].put(wire.dumps({"t": ti, **{f: tr[f][i].tolist() for f in ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world")}}))
                    if echo_state is not None:
                        echo_state.truth(b, ti, per_body[j][0], i)
            k += m
            if echo_state is not None:
                echo_state.report()
    except KeyboardInterrupt:
        pass
    finally:
        for p in [*pubs.values(), *truth_pubs.values()] + ([frame_pub] if frame_pub else []):
            p.undeclare()
        if echo_state is not None:
            time.sleep(0.3)
            echo_state.report(force=True)
            echo_state.close()
    return sent


class _Echo:
    """Prints, once a second, the estimates received against the simulator's truth."""

    def __init__(self, session: zenoh.Session):
        self._truth: dict = {}
        self._err: dict = {}
        self._last = time.monotonic()
        self._sub = session.declare_subscriber("posedot/*/state", self._on_state)

    def truth(self, body, t, tr, i):
        self._truth[(body, t)] = (tr["v"][i], tr["omega"][i])
        if len(self._truth) > 200_000:
            for key in list(self._truth)[:100_000]:
                del self._truth[key]

    def _on_state(self, sample):
        msg = wire.loads(sample.payload.to_bytes(), str(sample.encoding))
        ref = self._truth.get((msg["body"], msg.get("t")))
        e = self._err.setdefault(msg["body"], [0, 0.0, 0.0, msg["mode"]])
        e[0] += 1
        if ref is not None and msg["valid"]:
            e[1] = max(e[1], float(np.abs(np.array(msg["v"]) - ref[0]).max()))
            e[2] = max(e[2], float(np.abs(np.array(msg["omega"]) - ref[1]).max()))

    def report(self, force=False):
        now = time.monotonic()
        if not force and now - self._last < 1.0:
            return
        self._last = now
        for body, (count, ev, eo, mode) in sorted(self._err.items()):
            print(f"{body}: {count} estimates ({mode}), max |v - truth| {ev * 1e3:.2f} mm/s, max |omega - truth| {eo:.4f} rad/s", flush=True)
        self._err.clear()
        sys.stdout.flush()

    def close(self):
        self._sub.undeclare()
