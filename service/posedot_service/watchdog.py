"""Supervision of the service's threads: a dead or stalled thread makes the service unhealthy, never silent."""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger("posedot.service")


class Watchdog:
    """Each supervised thread beats on every pass of its loop; the watchdog checks them four times a second.

    A thread that is no longer alive, or that has work and has not beaten for
    stall_timeout seconds, is a failure: `on_failure(reason)` runs once, on the
    watchdog's thread.
    """

    def __init__(self, stall_timeout: float, on_failure):
        self.stall_timeout = stall_timeout
        self._on_failure = on_failure
        self._watched: dict = {}  # name -> (thread, has_work)
        self._beats: dict = {}  # name -> last beat, monotonic
        self.failure: str | None = None

    def watch(self, name: str, thread: threading.Thread, has_work=lambda: True) -> None:
        self._watched[name] = (thread, has_work)
        self._beats[name] = time.monotonic()

    def beat(self, name: str) -> None:
        self._beats[name] = time.monotonic()

    def waiting(self, name: str) -> None:
        """The thread blocks for its next piece of work: not stalled, however long that takes."""
        self._beats[name] = None

    def check(self, now: float) -> str | None:
        for name, (thread, has_work) in self._watched.items():
            if not thread.is_alive():
                return f"thread {name} died"
            beat = self._beats[name]
            if beat is None:
                continue
            idle = now - beat
            if idle > self.stall_timeout and has_work():
                return f"thread {name} made no progress for {idle:.1f} s with work waiting"
        return None

    def run(self, running: threading.Event) -> None:
        while running.is_set() and self.failure is None:
            time.sleep(0.25)
            if not running.is_set():
                return
            try:
                reason = self.check(time.monotonic())
            except Exception as exc:  # noqa: BLE001 - the watchdog must outlive what it checks
                reason = f"watchdog check failed: {exc!r}"
            if reason is not None:
                self.failure = reason
                log.error("posedot unhealthy: %s", reason)
                self._on_failure(reason)
