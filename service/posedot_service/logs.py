"""Logging that a flood of bad input cannot turn into a flood of lines."""

from __future__ import annotations

import logging
import math
import time
from collections import defaultdict

log = logging.getLogger("posedot.service")


class RateLimitedLog:
    """At most one line per (key, reason) per interval; counts what it held back."""

    def __init__(self, interval: float = 5.0):
        self.interval = interval
        self._last: dict = {}
        self._held: dict = defaultdict(int)

    def warning(self, key: str, reason: str, message: str) -> None:
        now = time.monotonic()
        if len(self._last) > 4096:  # many distinct keys (a sprayer): forget, rather than grow
            self._last.clear()
            self._held.clear()
        k = (key, reason)
        if now - self._last.get(k, -math.inf) >= self.interval:
            held = self._held.pop(k, 0)
            more = f" ({held} more like it held back)" if held else ""
            log.warning("%s: %s%s", key, message, more)
            self._last[k] = now
        else:
            self._held[k] += 1
