"""Load generator for `posedot bench service`: paced per-pose or frame messages, stamped with wall time.

python -m posedot_service.loadgen --connect ENDPOINT --bodies 100 --rate 360 --duration 5 [--frames]
Prints one JSON line: {"sent": poses, "seconds": elapsed, "late": ticks sent behind schedule}.
"""

from __future__ import annotations

import argparse
import json
import struct
import time

import msgpack
import numpy as np
import zenoh

from posedot.synthetic import truth
from posedot_service.zconfig import zenoh_config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--bodies", type=int, default=100)
    ap.add_argument("--rate", type=float, default=360.0, help="poses per second per body")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--frames", action="store_true")
    ap.add_argument("--key", default="mocap/{body}/pose")
    ap.add_argument("--frame-key", default="mocap/frame")
    ap.add_argument("--start-at", type=float, default=0.0, help="wall time to start at (to line up with a subscriber)")
    args = ap.parse_args()
    session = zenoh.open(zenoh_config(connect=[args.connect]))
    names = [f"b{k:03d}" for k in range(args.bodies)]
    enc = zenoh.Encoding("application/msgpack")
    block = zenoh.CongestionControl.BLOCK  # a benchmark must not drop at the source
    pubs = [session.declare_publisher(args.key.replace("{body}", b), encoding=enc, congestion_control=block) for b in names]
    frame_pub = session.declare_publisher(args.frame_key, encoding=enc, congestion_control=block)
    ticks = int(args.duration * args.rate)
    # one second of motion per body, reused: the estimator sees smooth, valid poses. Messages are
    # encoded up front with "t" first, and only its 8 bytes are written at send time, so that the
    # generator costs little next to what it measures (the raw baseline uses the same messages).
    tt = np.arange(int(args.rate)) / args.rate
    motion = [truth(tt + 10 * k) for k in range(min(args.bodies, 8))]
    P = [[m["p"][i].tolist() for i in range(len(tt))] for m in motion]
    Q = [[m["q"][i].tolist() for i in range(len(tt))] for m in motion]
    if args.frames:
        encoded = [[bytearray(msgpack.packb({"t": 0.0, "bodies": {b: {"p": P[i % 8][j], "q": Q[i % 8][j]} for i, b in enumerate(names)}}))] for j in range(len(tt))]
    else:
        encoded = [[bytearray(msgpack.packb({"t": 0.0, "p": P[i % 8][j], "q": Q[i % 8][j]})) for i in range(len(names))] for j in range(len(tt))]
    t_at = 4  # after the map header, "t" (0xa1 0x74) and the float64 marker 0xcb
    assert encoded[0][0][: t_at] == b"\x82\xa1t\xcb" or encoded[0][0][: t_at] == b"\x83\xa1t\xcb"
    while time.time() < args.start_at:
        time.sleep(0.001)
    t0 = time.monotonic()
    late = 0
    sent = 0
    for k in range(ticks):
        delay = t0 + k / args.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.01:
            late += 1
        now = struct.pack(">d", time.time())
        messages = encoded[k % len(tt)]
        if args.frames:
            msg = messages[0]
            msg[t_at : t_at + 8] = now
            frame_pub.put(bytes(msg))
        else:
            for pub, msg in zip(pubs, messages):
                msg[t_at : t_at + 8] = now
                pub.put(bytes(msg))
        sent += args.bodies
    elapsed = time.monotonic() - t0
    time.sleep(0.5)
    session.close()
    print(json.dumps({"sent": sent, "seconds": elapsed, "late": late}), flush=True)


if __name__ == "__main__":
    main()
