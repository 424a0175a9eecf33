"""Logging that a flood of bad input cannot turn into a flood of lines."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

log = logging.getLogger("posedot.service")


class RateLimitedLog:
    """At most `rate` warning lines a second over all keys (a token bucket of one second's worth).

    What is held back is counted by reason only (a bounded set), never by key, so a
    sprayer of random keys grows nothing; the next line written says what was held back.
    """

    def __init__(self, rate: float = 20.0):
        self.rate = float(rate)
        self._tokens = self.rate
        self._last = time.monotonic()
        self._held: Counter = Counter()
        self._lock = threading.Lock()  # the worker and the query threads both warn
        self.written = 0
        self.suppressed = 0

    def warning(self, key: str, reason: str, message: str) -> None:
        with self._lock:
            now = time.monotonic()
            self._tokens = min(self.rate, self._tokens + (now - self._last) * self.rate)
            self._last = now
            if self._tokens < 1.0:
                self._held[reason] += 1
                self.suppressed += 1
                return
            self._tokens -= 1.0
            held, self._held = self._held, Counter()
            self.written += 1
        more = f" ({sum(held.values())} more held back: {dict(held)})" if held else ""
        log.warning("%s: %s%s", _printable(key), _printable(message), more)


def _printable(text: str, limit: int = 300) -> str:
    """Key names and messages come from the network: shown escaped and cut, never as raw control characters."""
    text = text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
    return text.encode("unicode_escape", "backslashreplace").decode("ascii") if not text.isprintable() else text
