"""`posedot replay`, `query` and `watch`: a recording into the live service; its history and live table out of it (on posedot.client)."""

from __future__ import annotations

import csv
import json
import math
import sys
import time

import numpy as np
import zenoh

from posedot.client import Client, ClientError
from posedot.recordings import output_columns, read_poses
from posedot.timebase import seconds

from . import advanced, wire
from .config import InputSettings

_MSGPACK = zenoh.Encoding(wire.MSGPACK)


def service_input(replies: list[dict]) -> dict:
    """The input units and quaternion order that the answering services expect; ValueError if they disagree."""
    seen = {json.dumps({k: r["config"].get(k, d) for k, d in _INPUT_DEFAULTS.items()}, sort_keys=True) for r in replies}
    if len(seen) > 1:
        raise ValueError(f"the services that answered expect different input ({'; '.join(sorted(seen))}): replay to one of them")
    return json.loads(seen.pop()) if seen else dict(_INPUT_DEFAULTS)


_INPUT_DEFAULTS = {k: getattr(InputSettings(), k) for k in ("quat_order", "position_unit", "time_unit")}  # the service's own defaults


def replay(session: zenoh.Session, path, body: str, key: str = "mocap/{body}/pose", speed: float = 1.0, loop: bool = False, format=None,
           read: dict | None = None, target: dict | None = None, advanced_pub: bool = False) -> int:
    """Publish a recording per the input contract at its own pace times speed (0: as fast as possible).

    read: how to read the file (read_poses' quat_order, columns, position_unit,
    time_unit); target: what the service expects (service_input()), into which the
    SI poses are converted. With loop, each pass is shifted by the recording's span
    plus one period, so that timestamps keep increasing. Returns the number of poses sent.
    """
    from posedot.recordings import NS_PER, POSITION_UNITS

    tab = read_poses(path, format=format, on_error="skip", **(read or {}))
    target = {**_INPUT_DEFAULTS, **(target or {})}
    keep = np.flatnonzero(~tab.skipped)
    if len(keep) == 0:
        return 0
    t = tab.t[keep]
    ns = tab.time_column == "t_ns"
    secs = seconds(t)
    period = float(np.median(np.diff(secs))) if len(secs) > 1 else 0.0
    shift_s = secs[-1] - secs[0] + period
    per_unit = 1.0 if ns else NS_PER[target["time_unit"]] * 1e-9  # float t goes out in the service's unit; t_ns is ns by name
    pub = advanced.publisher(session, key.replace("{body}", body), advanced_pub, encoding=_MSGPACK,
                             congestion_control=zenoh.CongestionControl.BLOCK)
    tkey = "t_ns" if ns else "t"
    present = tab.present[keep]
    p = (tab.p[keep] / POSITION_UNITS[target["position_unit"]]).tolist()
    q = tab.q[keep][:, [1, 2, 3, 0]].tolist() if target["quat_order"] == "xyzw" else tab.q[keep].tolist()
    sent = 0
    passes = 0
    try:
        while True:
            offset = passes * shift_s
            wall0 = time.monotonic()
            for i in range(len(t)):
                if speed > 0:
                    delay = wall0 + (secs[i] - secs[0]) / speed - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                ti = int(t[i]) + int(round(offset * 1e9)) if ns else (float(t[i]) + offset) / per_unit
                msg = {tkey: ti, "p": p[i], "q": q[i]} if present[i] else {tkey: ti, "valid": False}
                pub.put(wire.dumps(msg))
                sent += 1
            passes += 1
            if not loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        pub.undeclare()
    return sent


def write_messages(messages: list[dict], fmt: str, out=sys.stdout) -> None:
    """State messages as CSV (the columns of `posedot estimate`) or JSON lines (NaN as null)."""
    if fmt == "json":
        for m in messages:
            out.write(json.dumps(_json_safe(m), allow_nan=False) + "\n")
        return
    if not messages:
        return
    tcol = "t_ns" if "t_ns" in messages[0] else "t"
    with_imu = "imu" in messages[0]
    imu_time = with_imu and tcol in messages[0]["imu"]  # an IMU on a clock of its own ([imu.<body>] time_offset)
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["body", *output_columns(tcol, with_imu, f"imu_{tcol}" if imu_time else None)])
    for m in messages:
        row = [m["body"], m[tcol], int(m["valid"]), m["n"]]
        for name in ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha"):
            row += [_num(x) for x in m[name]]
        if with_imu:
            row += [_num(x) for x in m["imu"]["accel"]] + [_num(x) for x in m["imu"]["gyro"]]
        if imu_time:
            row.append(repr(m["imu"][tcol]))  # every digit, as the time column
        w.writerow(row)


def _num(x) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.10g}"


def _json_safe(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, list):
        return [_json_safe(x) for x in obj]
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    return obj


def watch_table(status_replies: list[dict], latest: dict) -> str:
    """The text of one `posedot watch` screen: a row per body and instance."""
    lines = [f"{'body':<16} {'instance':<18} {'rate Hz':>9} {'age s':>7} {'|v| m/s':>9} {'|ω| rad/s':>10} {'latency ms':>11} "
             f"{'rejected':>9} {'published':>10}"]
    for st in sorted(status_replies, key=lambda s: s["instance"]):
        for body, b in sorted(st["bodies"].items()):
            m = latest.get(body)
            speed = _norm(m["v"]) if m else float("nan")
            spin = _norm(m["omega"]) if m else float("nan")
            lat, age = b.get("latency_ms"), b.get("age_s")
            lines.append(
                f"{body:<16} {st['instance'][:18]:<18} {b['rate_hz']:>9.1f} {(age if age is not None else float('nan')):>7.1f} "
                f"{speed:>9.3f} {spin:>10.3f} {(lat if lat is not None else float('nan')):>11.2f} {sum(b['rejected'].values()):>9d} "
                f"{b['published']:>10d}"
            )
    if len(lines) == 1:
        lines.append("(no bodies yet)")
    return "\n".join(lines)


def _norm(v) -> float:
    vals = [x if x is not None else float("nan") for x in v]
    return math.sqrt(sum(x * x for x in vals))


class _Keys:
    """Single key presses from a terminal (cbreak mode while open); nothing elsewhere."""

    def __init__(self, stream):
        self.stream, self._saved = stream, None

    def __enter__(self):
        try:
            import termios
            import tty

            if self.stream.isatty():
                self._saved = termios.tcgetattr(self.stream)
                tty.setcbreak(self.stream)
        except (ImportError, OSError, ValueError):  # no terminal, or not a POSIX one
            self._saved = None
        return self

    def pressed(self, timeout: float) -> str:
        """The key pressed within timeout seconds, or "" (after sleeping the timeout without a terminal)."""
        if self._saved is None:
            time.sleep(timeout)
            return ""
        import select

        ready, _, _ = select.select([self.stream], [], [], timeout)
        return self.stream.read(1) if ready else ""

    def __exit__(self, *exc):
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream, termios.TCSADRAIN, self._saved)
        return False


def _first_states(client: Client, latest: dict, wait: float = 1.0) -> None:
    """Waits up to wait seconds for a state of every body the instances report, so that the first screen shows them:
    a new subscriber gets its first states after the service's next pass over its matching (0.1 s) and a round trip.
    A body still without one (its stream stopped before watch began) gets its newest retained state, by a query."""
    known = {b for st in client.status() for b in st.get("bodies", {})}
    end = time.monotonic() + wait
    while known - latest.keys() and time.monotonic() < end:
        time.sleep(0.02)
    for body in sorted(known - latest.keys()):
        try:
            state = client.latest(body)
        except (ClientError, ValueError):  # gone, or a name no query can carry: its row shows what @status says
            continue
        if state is not None:
            latest.setdefault(body, state.message)


def watch(source, prefix: str = "posedot", interval: float = 0.25, count: int | None = None, out=sys.stdout, keys=None) -> None:
    """A live table, one row per body and instance, refreshed every interval seconds (count times, or until q or Ctrl-C).

    source: a posedot.client.Client, or a zenoh session to make one on (with prefix).
    """
    client = source if isinstance(source, Client) else Client(session=source, prefix=prefix)
    latest: dict = {}
    tty = out.isatty()
    shown = 0
    try:
        with client.subscribe("*", lambda s: latest.__setitem__(s.body, s.message)), _Keys(keys or sys.stdin) as k:
            _first_states(client, latest)
            while count is None or shown < count:
                screen = watch_table(client.status(), latest)
                stamp = time.strftime("%H:%M:%S")
                if tty:
                    out.write("\x1b[H\x1b[2J")
                out.write(f"posedot watch — {client.prefix}/** — {stamp} (q or Ctrl-C to stop)\n{screen}\n")
                out.flush()
                shown += 1
                if count is not None and shown >= count:
                    break
                if k.pressed(interval).lower() == "q":
                    break
    except KeyboardInterrupt:
        pass
