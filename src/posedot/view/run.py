"""`posedot view`: a running service's live estimates into a viewer (Foxglove live and/or MCAP; Rerun), no code on the lab's side."""

from __future__ import annotations

import logging
import threading
import time

from posedot.client import Client

log = logging.getLogger("posedot.view")


def view(client: Client, sinks: list, body: str = "*", duration: float | None = None, stop: threading.Event | None = None,
         ready: threading.Event | None = None, mode: str | None = None) -> dict:
    """Logs every live state of body (a name or wildcard; of mode, if given) into each sink until stop is set, duration
    passes or Ctrl-C.

    A sink that raises is logged and counted, not fatal. Returns the counts: states, dropped, sink_errors.
    """
    stop = stop or threading.Event()
    end = None if duration is None else time.monotonic() + duration
    errors = 0
    states = 0
    with client.stream(body) as stream:
        if ready is not None:
            ready.set()
        try:
            while not stop.is_set() and (end is None or time.monotonic() < end):
                state = stream.get(timeout=0.1)
                if state is None or (mode is not None and state.mode != mode):
                    continue
                states += 1
                for sink in sinks:
                    try:
                        sink.log(state)
                    except Exception:  # noqa: BLE001 - one bad state or viewer must not end the view
                        errors += 1
                        log.exception("posedot view: %s failed on %s at t=%s", type(sink).__name__, state.body, state.t)
        except KeyboardInterrupt:
            pass
        dropped = stream.dropped
    return {"states": states, "dropped": dropped, "sink_errors": errors}
