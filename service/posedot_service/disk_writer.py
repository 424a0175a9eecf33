"""The history's folds on their way to disk: the bounded queue they wait in, and the commits that write them."""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict

import numpy as np

from .disk import DiskHistory

log = logging.getLogger("posedot.service")
COMMIT_EVERY = 0.25  # seconds between commits: what a SIGKILL can cost at most, with the fold interval
_TRIM_EVERY = 5.0  # seconds between retention passes


def slot_name(names: list, slot: int) -> str | None:
    """The body a slot held when names was taken (take_pending), or None."""
    return names[slot] if slot < len(names) else None


class Pending:
    """Folds handed over by the store (each table's appends and the slots' names then), and forgets, in order.

    submit() never blocks: past max_pending bytes a fold is dropped from the disk
    (it stays in memory) and its rows are counted.
    """

    def __init__(self, max_pending: int, counters):
        self.max_pending = max_pending
        self.counters = counters
        self._cv = threading.Condition()
        self._items: list = []
        self._pending = 0
        self.stats = {"written_bytes": 0, "written_rows": 0, "commits": 0, "used_bytes": 0, "file_bytes": 0}  # read by @status, without the db

    # -- the store's side -----------------------------------------------------------------
    def submit(self, folded: list, names: list) -> None:
        """One fold's appends, (kind, slots, keys, rows) per table, and the slots' names then."""
        size = sum(f[3].nbytes for f in folded)
        if not size:
            return
        with self._cv:
            if self._pending + size > self.max_pending:
                self.counters["history_disk_dropped_rows"] += sum(len(f[1]) for f in folded)
                return
            self._items.append(("fold", folded, names))
            self._pending += size

    def forget(self, body: str, kind: str | None = None) -> None:
        """The body's chunks (of one kind, or all) deleted, after what was submitted before."""
        with self._cv:
            self._items.append(("forget", body, kind))

    def has_work(self) -> bool:
        return bool(self._items)

    def take(self) -> list:
        with self._cv:
            items, self._items, self._pending = self._items, [], 0
        return items


def fold_rows(items: list) -> int:
    """The rows the folds among items hold (what is counted when they are lost)."""
    return sum(len(f[1]) for it in items if it[0] == "fold" for f in it[1])


class DiskWriter(Pending):
    """Commits what is pending every COMMIT_EVERY (in the writer's process: disk_process)."""

    def __init__(self, disk: DiskHistory, max_pending: int, counters):
        super().__init__(max_pending, counters)
        self.disk = disk

    def finish(self) -> None:
        """Writes what is left (after the thread has stopped), then closes the file: a SIGTERM loses nothing.
        Never raises: a stop must complete (a history still being read back at start may hold the file)."""
        items = self.take()
        try:
            self._write(items)
        except Exception as exc:  # noqa: BLE001
            self.counters["history_disk_errors"] += 1
            log.warning("history not all written to disk at stop: %s: %s", type(exc).__name__, exc)
        try:
            self.disk.close()
        except Exception as exc:  # noqa: BLE001
            log.warning("history file not closed cleanly: %s: %s", type(exc).__name__, exc)

    # -- the writer's thread --------------------------------------------------------------
    def run(self, running: threading.Event, beat) -> None:
        """Commits every COMMIT_EVERY until running is cleared, then once more with what is left."""
        next_trim = time.monotonic() + _TRIM_EVERY
        while True:
            beat()
            stopping = not running.is_set()
            if not stopping:
                time.sleep(COMMIT_EVERY)
            items = self.take()
            try:
                self._write(items)
                if stopping or time.monotonic() > next_trim:
                    next_trim = time.monotonic() + _TRIM_EVERY
                    self.disk.trim()
                    self.stats.update(used_bytes=self.disk.used_bytes(), file_bytes=self.disk.file_bytes())
            except Exception as exc:  # noqa: BLE001 - a full or failing disk costs the disk copy, never the service
                self.counters["history_disk_errors"] += 1
                self.counters["history_disk_dropped_rows"] += fold_rows(items)
                log.warning("history not written to disk: %s: %s", type(exc).__name__, exc)
            if stopping:
                return

    def _write(self, items: list) -> None:
        """The items in order, in as few commits as the forgets and renamed slots allow: one chunk per kind, body
        and time type each."""
        batch, names = defaultdict(list), None  # (kind, ns) -> the appends of consecutive folds that name the slots alike
        for item in items:
            if item[0] == "forget" or (names is not None and item[2] != names):
                self._flush(batch, names)
                batch, names = defaultdict(list), None
            if item[0] == "forget":
                self.disk.forget(item[1], item[2])
                continue
            names = item[2]
            for kind, slots, keys, rows in item[1]:
                batch[(kind, keys.dtype.kind == "i")].append((slots, keys, rows))
        self._flush(batch, names)

    def _flush(self, batch: dict, names) -> None:
        """One commit of the batch, each body's rows one chunk per kind and time type."""
        chunks = []
        for (kind, _ns), parts in batch.items():
            slots, keys, rows = (np.concatenate([p[k] for p in parts]) for k in range(3))
            if not len(slots):
                continue
            order = np.argsort(slots, kind="stable")  # each body's rows stay in their order
            slots, keys, rows = slots[order], keys[order], rows[order]
            edges = [0, *(np.flatnonzero(np.diff(slots)) + 1).tolist(), len(slots)]
            for a, b in zip(edges[:-1], edges[1:]):
                name = slot_name(names, int(slots[a]))
                if name is not None:
                    chunks.append((kind, name, keys[a:b], rows[a:b]))
        if chunks:
            self.stats["written_bytes"] += self.disk.write(chunks)
            self.stats["written_rows"] += sum(len(c[2]) for c in chunks)
            self.stats["commits"] += 1
