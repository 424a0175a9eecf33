"""Bounded per-body history: rows of numbers in time order, trimmed by age and count."""

from __future__ import annotations

import numpy as np

from .timerange import TimeRange


class History:
    """An append-only table of (timestamp, row), bounded by age (seconds) and length.

    Timestamps keep the stream's own type (int64 ns or float s); rows are
    float64 vectors of a fixed width. Appends are amortised O(1).
    """

    def __init__(self, width: int, duration: float, max_rows: int, ns: bool):
        self.width, self.duration, self.max_rows, self.ns = width, duration, max_rows, ns
        self._keys = np.empty(0, dtype=np.int64 if ns else np.float64)
        self._rows = np.empty((0, width))
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    def _seconds(self, keys: np.ndarray) -> np.ndarray:
        return keys.astype(np.float64) * 1e-9 if self.ns else keys

    def append(self, keys, rows: np.ndarray, pick: np.ndarray | None = None) -> None:
        """Adds rows in time order; with pick, keys[pick] and rows[pick] (taken straight into the table)."""
        keys = np.asarray(keys, dtype=self._keys.dtype)
        m = len(keys) if pick is None else len(pick)
        if m == 0:
            return
        if self._end + m > len(self._keys):
            live = self._end - self._start
            cap = max(1024, 2 * (live + m))
            nk, nr = np.empty(cap, dtype=self._keys.dtype), np.empty((cap, self.width))
            nk[:live] = self._keys[self._start : self._end]
            nr[:live] = self._rows[self._start : self._end]
            self._keys, self._rows, self._start, self._end = nk, nr, 0, live
        if pick is None:
            self._keys[self._end : self._end + m] = keys
            self._rows[self._end : self._end + m] = rows
        else:
            np.take(keys, pick, out=self._keys[self._end : self._end + m], mode="clip")  # "raise" buffers out
            np.take(rows, pick, axis=0, out=self._rows[self._end : self._end + m], mode="clip")
        self._end += m
        first = max(self._start, self._end - self.max_rows)
        span = int(self.duration * 1e9) if self.ns else self.duration
        oldest = self._keys[self._end - 1] - span
        first = max(first, self._start + int(np.searchsorted(self._keys[self._start : self._end], oldest, "left")))
        self._start = first

    def keys(self) -> np.ndarray:
        return self._keys[self._start : self._end]

    def rows(self) -> np.ndarray:
        return self._rows[self._start : self._end]

    def select(self, rng: TimeRange) -> slice:
        """Index range (into keys()/rows()) of the entries whose time in seconds is in rng."""
        t = self._seconds(self.keys())
        a = np.searchsorted(t, rng.start, "right" if rng.start_open else "left")
        b = np.searchsorted(t, rng.end, "left" if rng.end_open else "right")
        return slice(int(a), int(max(a, b)))
