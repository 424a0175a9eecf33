"""Bounded histories of many bodies in one table: per body slot, rows in time order, trimmed by age and count."""

from __future__ import annotations

import mmap

import numpy as np
from numba import njit

import posedot  # noqa: F401 - first: it keys numba's cache on the sources (posedot.kernel_cache)

from .timerange import TimeRange


@njit(cache=True, nogil=True)  # without the GIL: first touches of new pages cost the worker nothing
def _append(slots, keys, rows, first, t_keys, t_rows, bounds, max_rows, span):
    """Rows first.. into their slots' regions; returns the index of the first row not stored (a slot is full).

    A slot's region [start, end) moves to the front when its dead prefix is as long
    as its live part, so each row is copied O(1) times and a slow body touches
    only about twice its own history, whatever the table's width.
    """
    cap = t_keys.shape[1]
    width = t_rows.shape[2]
    for i in range(first, len(slots)):
        b = slots[i]
        start, end = bounds[b, 0], bounds[b, 1]
        if start > 0 and start >= end - start:
            live = end - start
            for j in range(live):
                t_keys[b, j] = t_keys[b, start + j]
                for c in range(width):
                    t_rows[b, j, c] = t_rows[b, start + j, c]
            start, end = 0, live
        if end == cap:  # live part over half the capacity: the caller grows the table
            bounds[b, 0], bounds[b, 1] = start, end
            return i
        t_keys[b, end] = keys[i]
        for c in range(width):
            t_rows[b, end, c] = rows[i, c]
        end += 1
        if end - start > max_rows:
            start = end - max_rows
        oldest = keys[i] - span
        while t_keys[b, start] < oldest:
            start += 1
        bounds[b, 0], bounds[b, 1] = start, end
    return len(slots)


def _zeros(shape: tuple, dtype) -> np.ndarray:
    """A zeroed array in its own anonymous mapping: untouched pages cost no memory.

    Not np.zeros: numpy advises huge pages for large arrays, and where the kernel
    then compacts memory on each fault (THP defrag=madvise on a fragmented host),
    every first write to a new page costs several times more (seen on this project's
    machines); a history is written a row at a time, so every row pays it.
    """
    nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if nbytes == 0:
        return np.zeros(shape, dtype)
    return np.frombuffer(mmap.mmap(-1, nbytes), dtype).reshape(shape)


@njit(cache=True, nogil=True)
def _move_live(keys, rows, bounds, to_keys, to_rows, to_bounds):
    """Each slot's live region to the front of the same slot in larger tables."""
    for b in range(len(bounds)):
        start, end = bounds[b, 0], bounds[b, 1]
        to_keys[b, : end - start] = keys[b, start:end]
        to_rows[b, : end - start] = rows[b, start:end]
        to_bounds[b, 0], to_bounds[b, 1] = 0, end - start


class Histories:
    """Append-only tables of (timestamp, row) for body slots 0.., each bounded by age (seconds) and length.

    Timestamps keep the streams' own type (int64 ns or float s); rows are
    float64 vectors of a fixed width. Each slot's timestamps must increase.
    One compiled call stores a whole batch of rows of any slots.
    """

    def __init__(self, width: int, duration: float, max_rows: int, ns: bool):
        self.width, self.duration, self.max_rows, self.ns = width, duration, int(max_rows), ns
        self._span = np.int64(int(duration * 1e9)) if ns else np.float64(duration)
        self._keys = np.zeros((0, 0), dtype=np.int64 if ns else np.float64)
        self._rows = np.zeros((0, 0, width))
        self._bounds = np.zeros((0, 2), np.int64)  # per slot: start, end

    def append(self, slots: np.ndarray, keys: np.ndarray, rows: np.ndarray) -> None:
        """Rows of any slots, in arrival order (each slot's own keys increasing)."""
        slots = np.ascontiguousarray(slots, dtype=np.int64)
        if len(slots) == 0:
            return
        keys = np.ascontiguousarray(keys, dtype=self._keys.dtype)
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        if rows.shape != (len(slots), self.width):
            raise ValueError(f"rows must be ({len(slots)}, {self.width}), got {rows.shape}")
        need = int(slots.max()) + 1
        if need > len(self._bounds):
            self._resize(max(need, 2 * len(self._bounds)), self._keys.shape[1])
        first = 0
        while True:
            first = _append(slots, keys, rows, first, self._keys, self._rows, self._bounds, self.max_rows, self._span)
            if first == len(slots):
                return
            self._resize(len(self._bounds), max(64, 2 * self._keys.shape[1]))

    def _resize(self, slots: int, cap: int) -> None:
        keys = _zeros((slots, cap), self._keys.dtype)
        rows = _zeros((slots, cap, self.width), np.float64)
        bounds = np.zeros((slots, 2), np.int64)
        _move_live(self._keys, self._rows, self._bounds, keys, rows, bounds)
        self._keys, self._rows, self._bounds = keys, rows, bounds

    @property
    def slots(self) -> int:
        """Slots the table has room for."""
        return len(self._bounds)

    def clear(self, slot: int) -> None:
        """Forget a slot's history (its body was evicted; the slot serves a new one)."""
        if slot < len(self._bounds):
            self._bounds[slot] = 0

    def count(self, slot: int) -> int:
        if slot >= len(self._bounds):
            return 0
        start, end = self._bounds[slot]
        return int(end - start)

    def keys(self, slot: int) -> np.ndarray:
        """The slot's timestamps in order (a view: copy it before releasing the table's lock)."""
        start, end = self._bounds[slot]
        return self._keys[slot, start:end]

    def rows(self, slot: int) -> np.ndarray:
        start, end = self._bounds[slot]
        return self._rows[slot, start:end]

    def stale_slots(self, slots: np.ndarray, keys: np.ndarray) -> list[int]:
        """Slots whose first new key is not after their newest stored one (a stream that restarted its clock)."""
        held = slots < len(self._bounds)
        if not held.any():
            return []
        u, first = np.unique(slots[held], return_index=True)
        start, end = self._bounds[u, 0], self._bounds[u, 1]
        live = end > start
        u, first, end = u[live], first[live], end[live]
        stale = keys[held][first] <= self._keys[u, end - 1]
        return u[stale].tolist()

    def last_key(self, slot: int):
        """The slot's newest timestamp, as a Python number (None: nothing stored)."""
        return self.keys(slot)[-1].item() if self.count(slot) else None

    def select(self, slot: int, rng: TimeRange) -> slice:
        """Index range (into keys(slot)/rows(slot)) of the entries whose time in seconds is in rng."""
        keys = self.keys(slot)
        t = keys.astype(np.float64) * 1e-9 if self.ns else keys
        a = np.searchsorted(t, rng.start, "right" if rng.start_open else "left")
        b = np.searchsorted(t, rng.end, "left" if rng.end_open else "right")
        return slice(int(a), int(max(a, b)))
