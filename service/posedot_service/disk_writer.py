"""The thread that writes the history's folds to disk: off the worker's path, bounded, and counted when it must drop."""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from numba import njit

from .disk import DiskHistory
from .store import EST_WIDTH, POSE_WIDTH, slot_name

log = logging.getLogger("posedot.service")
COMMIT_EVERY = 0.25  # seconds between commits: what a SIGKILL can cost at most, with the fold interval
_TRIM_EVERY = 5.0  # seconds between retention passes


class DiskWriter:
    """Folds handed over by the store (its chunks and the slots' names then), one commit per interval.

    submit() never blocks: past max_pending bytes a fold is dropped from the disk
    (it stays in memory) and its rows are counted.
    """

    def __init__(self, disk: DiskHistory, max_pending: int, counters):
        self.disk = disk
        self.max_pending = max_pending
        self.counters = counters
        self._cv = threading.Condition()
        self._items: list = []
        self._pending = 0
        self.stats = {"written_bytes": 0, "commits": 0, "used_bytes": 0, "file_bytes": 0}  # read by @status, without the db

    # -- the store's side -----------------------------------------------------------------
    def submit(self, pose_chunks: list, est_chunks: dict, names: list) -> None:
        size = sum(c[2].nbytes for c in pose_chunks) + sum(c[2].nbytes for cs in est_chunks.values() for c in cs)
        if not size:
            return
        with self._cv:
            if self._pending + size > self.max_pending:
                self.counters["history_disk_dropped_rows"] += sum(len(c[0]) for c in pose_chunks) + sum(
                    len(c[0]) for cs in est_chunks.values() for c in cs)
                return
            self._items.append(("fold", pose_chunks, est_chunks, names))
            self._pending += size

    def forget(self, body: str, kind: str | None = None) -> None:
        """The body's chunks (of one kind, or all) deleted, after what was submitted before."""
        with self._cv:
            self._items.append(("forget", body, kind))

    def has_work(self) -> bool:
        return bool(self._items)

    def finish(self) -> None:
        """Writes what is left (after the thread has stopped), then closes the file: a SIGTERM loses nothing.
        Never raises: a stop must complete (a history still being read back at start may hold the file)."""
        with self._cv:
            items, self._items = self._items, []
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
            with self._cv:
                items, self._items, self._pending = self._items, [], 0
            try:
                self._write(items)
                if stopping or time.monotonic() > next_trim:
                    next_trim = time.monotonic() + _TRIM_EVERY
                    self.disk.trim()
                    self.stats.update(used_bytes=self.disk.used_bytes(), file_bytes=self.disk.file_bytes())
            except Exception as exc:  # noqa: BLE001 - a full or failing disk costs the disk copy, never the service
                self.counters["history_disk_errors"] += 1
                self.counters["history_disk_dropped_rows"] += sum(len(c[0]) for it in items if it[0] == "fold" for c in _all(it))
                log.warning("history not written to disk: %s: %s", type(exc).__name__, exc)
            if stopping:
                return

    def _write(self, items: list) -> None:
        """The items in order, in as few commits as the forgets allow: one chunk per kind, body and time type each."""
        groups: dict = defaultdict(list)  # (kind, body, ns) -> [(keys, rows)], in order
        batch, names = defaultdict(list), None  # the chunks of consecutive folds that name the slots alike
        for item in items:
            if item[0] == "forget" or (names is not None and item[3] != names):
                _split(batch, names, groups)
                batch, names = defaultdict(list), None
            if item[0] == "forget":
                self._flush(groups)
                self.disk.forget(item[1], item[2])
                continue
            names = item[3]
            for kind, chunks in (("pose", item[1]), *item[2].items()):
                batch[kind] += chunks
        _split(batch, names, groups)
        self._flush(groups)

    def _flush(self, groups: dict) -> None:
        if not groups:
            return
        chunks = [(kind, body, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
                  for (kind, body, _), parts in groups.items()]
        self.stats["written_bytes"] += self.disk.write(chunks)
        self.stats["commits"] += 1
        groups.clear()


def _all(item):
    return [*item[1], *(c for cs in item[2].values() for c in cs)]


def _split(batch: dict, names, groups: dict) -> None:
    """Chunks of many slots (per kind) into each body's part of groups: one compiled pass per kind and time type."""
    for kind, chunks in batch.items():
        for ns in (False, True):
            mine = [c for c in chunks if (c[1].dtype.kind == "i") == ns]
            if not mine:
                continue
            slots, keys, rows = (np.concatenate([c[k] for c in mine]) for k in range(3)) if len(mine) > 1 else mine[0]
            starts = np.zeros(int(slots.max()) + 2, np.int64)
            by_keys, by_rows = np.empty_like(keys), np.empty_like(rows)
            group_by_slot(np.ascontiguousarray(slots, np.int64), keys, np.ascontiguousarray(rows), by_keys, by_rows, starts)
            for slot in np.flatnonzero(np.diff(starts)).tolist():
                name = slot_name(names, slot)
                if name is not None:
                    a, b = int(starts[slot]), int(starts[slot + 1])
                    groups[(kind, name, ns)].append((by_keys[a:b], by_rows[a:b]))


@njit(cache=True, nogil=True)
def group_by_slot(slots, keys, rows, out_keys, out_rows, starts):
    """Rows reordered by slot, each slot's in their order: slot s's are out_*[starts[s]:starts[s + 1]].
    Without the GIL: the worker runs meanwhile (numpy's sort and fancy indexing held it for each call)."""
    counts = np.zeros(len(starts) - 1, np.int64)
    for i in range(len(slots)):
        counts[slots[i]] += 1
    for s in range(len(counts)):
        starts[s + 1] = starts[s] + counts[s]
    fill = starts[:-1].copy()
    for i in range(len(slots)):
        j = fill[slots[i]]
        fill[slots[i]] += 1
        out_keys[j] = keys[i]
        for c in range(rows.shape[1]):
            out_rows[j, c] = rows[i, c]


def open_durable(settings, counters):
    """(DiskWriter, None) for [history] dir, or (None, why not): never raises, so the service always starts."""
    h = settings.history
    if not h.dir:
        return None, None
    prefix = re.sub(r"[^A-Za-z0-9._-]", "_", settings.output.prefix)
    disk = DiskHistory(Path(h.dir).expanduser() / f"{prefix}.sqlite3", h.duration, h.max_samples, h.max_bytes)
    if not disk.open():
        log.warning("%s", disk.problem)
        return None, disk
    if disk.problem:
        log.warning("%s", disk.problem)
    return DiskWriter(disk, max(64 << 20, settings.queue.max_bytes), counters), disk


def restore(disk: DiskHistory, bodies, store, lock, counters, modes) -> None:
    """Each stored body's history back into memory, and its seq continued; before the worker takes any input."""
    widths = {"pose": POSE_WIDTH}
    for kind, body, ns, keys, rows in disk.load():
        if rows.shape[1] != widths.get(kind, EST_WIDTH):
            counters["history_not_restored"] += 1
            continue
        with lock:
            track = bodies.track(body, count=False)
            if track is None or (track.ns is not None and track.ns != ns):
                counters["history_not_restored"] += 1
                continue
            bodies.set_time_type(track, ns)
            with store.lock:
                store.restore(kind, track.slot, keys, rows)
            if kind in modes:
                bodies.continue_sequence(kind, track.slot, int(rows[-1, EST_WIDTH - 1]) + 1)
        counters["history_restored_rows"] += len(keys)
    counters["history_skipped_chunks"] += disk.skipped
