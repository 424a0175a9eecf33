"""A slow subscriber or a client of costly queries, in a process of its own: `python tests/slow_peer.py ENDPOINT slow|queries`.

Its own process because zenoh's receiving threads (two) are shared by every session of a process:
a callback blocked on this subscriber's full channel would stall the links of the service under test
(or the queries' replies) if they shared a process, which no deployment does.

stdout, one JSON line each: "ready"; [key, seq, t] per state taken (slow); ["reply", n, error or null] per query.
stdin: "catch-up" (take states as fast as they come), "stop".
"""

from __future__ import annotations

import json
import sys
import threading
import time

import msgpack
import zenoh

from zenoh_helpers import config, get, settle

SLOW_S = 0.02  # a sample, until told to catch up
HEAVY = "posedot/*/estimate?window=5;limit=5000"

_out_lock = threading.Lock()


def say(value) -> None:
    with _out_lock:
        print(json.dumps(value), flush=True)


def main(endpoint: str, role: str) -> None:
    session = zenoh.open(config(connect=endpoint))
    sub = None
    if role == "slow":
        sub = session.declare_subscriber("posedot/**", zenoh.handlers.FifoChannel(16))  # full: zenoh stops reading the link
    stop, catch_up = threading.Event(), threading.Event()

    def slow() -> None:
        while not stop.is_set():
            sample = sub.handler.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            msg = msgpack.unpackb(sample.payload.to_bytes())
            say([str(sample.key_expr), msg["seq"], msg["t"]])
            if not catch_up.is_set():
                time.sleep(SLOW_S)

    def heavy_queries() -> None:
        while not stop.is_set():
            ok, err = get(session, HEAVY, timeout=30)
            say(["reply", len(ok), err[0] if err else None])

    settle(session)
    threads = [threading.Thread(target=slow if role == "slow" else heavy_queries, daemon=True)]
    for th in threads:
        th.start()
    say("ready")
    for line in sys.stdin:
        if line.strip() == "catch-up":
            catch_up.set()
        elif line.strip() == "stop":
            break
    stop.set()
    for th in threads:
        th.join(timeout=40)
    if sub is not None:
        sub.undeclare()  # its full channel would hold the session's close
    session.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
