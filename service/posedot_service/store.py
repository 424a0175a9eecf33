"""The bodies' histories: raw poses and estimates, folded from the worker's chunks, and snapshots for queries."""

from __future__ import annotations

import threading

import numpy as np

import posedot
from posedot.regression import N_OUT, OUT_VALID, OUTPUTS
from posedot.timebase import seconds

from .config import HistorySettings
from .disk_writer import slot_name
from .history import Histories
from .query_options import QueryOptions, sample_margin
from .timerange import TimeRange

EST_WIDTH = N_OUT + 1 + 7 + 1  # solved row, n, p, q, seq
POSE_WIDTH = 8  # p, q, present


def estimate_table(est: posedot.Estimates, seq) -> np.ndarray:
    """The history's rows of estimates: the solved outputs, valid, n, p, q and seq (exact as a float below 2^53)."""
    table = np.empty((len(est), EST_WIDTH))
    for j, name in enumerate(OUTPUTS):
        table[:, 3 * j : 3 * j + 3] = getattr(est, name)
    table[:, OUT_VALID] = est.valid
    table[:, N_OUT] = est.n
    table[:, N_OUT + 1 : N_OUT + 4] = est.p
    table[:, N_OUT + 4 : N_OUT + 8] = est.q
    table[:, N_OUT + 8] = seq
    return table


class Store:
    """Chunks from the worker (under the service's lock) and the bounded histories (under `lock`).

    The worker only appends chunks; folding them into the histories, one compiled call
    per table, happens on another thread or before a query reads them.
    """

    def __init__(self, settings: HistorySettings, names=lambda: []):
        self.settings = settings
        self.names = names  # each slot's body name or None, read under the service's lock
        self.sink = None  # the DiskWriter that each fold is handed to, if the history is durable
        self.lock = threading.Lock()  # the histories; taken after the service's lock
        self._pose_chunks: list = []  # accepted poses not yet folded
        self._est_chunks: dict = {}  # mode -> estimates not yet folded
        self.poses: dict = {}  # ns -> Histories of every body's raw poses (and dropouts)
        self.estimates: dict = {}  # (mode, ns) -> Histories of every body's estimates
        self._started: set = set()  # slots whose first pose since the start was marked for the disk

    # -- the worker's side (under the service's lock) ---------------------------------
    def add_poses(self, slots, t, rows) -> None:
        self._pose_chunks.append((slots, t, rows))

    def add_estimates(self, mode: str, slots, est: posedot.Estimates, seq) -> None:
        table = estimate_table(est, seq)  # built here, a little per cycle, so folds stay short
        self._est_chunks.setdefault(mode, []).append((slots, est.t, table))

    def take_pending(self):
        """The chunks not yet folded and the slots' names now, handed over (the caller holds the service's lock)."""
        poses, estimates = self._pose_chunks, self._est_chunks
        self._pose_chunks, self._est_chunks = [], {}
        return poses, estimates, self.names() if self.sink is not None else []

    # -- the histories (under lock) ------------------------------------------------------
    def fold(self, pose_chunks: list, est_chunks: dict, names: list) -> None:
        """Move poses and estimates of past cycles into the bodies' bounded histories, and hand them to the disk."""
        folded = []  # (kind, slots, keys, rows) for the disk: the poses as appended, a state's time and seq only
        for ns in (False, True):
            poses = self._fold_into(self.poses, ns, ns, POSE_WIDTH, pose_chunks, ("pose", names))
            if poses:
                folded += [("pose", *poses), *self._starts(*poses[:2])]
            for mode, chunks in est_chunks.items():
                states = self._fold_into(self.estimates, (mode, ns), ns, EST_WIDTH, chunks, (mode, names))
                if states:
                    folded.append((mode, states[0], states[1], states[2][:, EST_WIDTH - 1 :]))
        if self.sink is not None:
            self.sink.submit(folded, names)

    def _starts(self, slots, keys) -> list:
        """A "start" marker at each slot's first pose since this service started or the slot was cleared: where the
        engine was fresh, so that the states re-estimated at the next start (restore.py) are those published."""
        if self.sink is None:
            return []
        first = {}
        for i, slot in enumerate(np.asarray(slots).tolist()):
            if slot not in self._started and slot not in first:
                first[slot] = i
        if not first:
            return []
        self._started.update(first)
        at = np.fromiter(first.values(), np.int64, len(first))
        return [("start", np.asarray(slots)[at], np.asarray(keys)[at], np.zeros((len(at), 1)))]

    def restore(self, kind: str, slot: int, keys: np.ndarray, rows: np.ndarray) -> None:
        """A body's history read back from disk, before anything new is folded (under lock)."""
        ns = keys.dtype.kind == "i"
        pose = kind == "pose"
        tables, key = (self.poses, ns) if pose else (self.estimates, (kind, ns))
        table = tables.get(key)
        if table is None:
            s = self.settings
            table = tables[key] = Histories(POSE_WIDTH if pose else EST_WIDTH, s.duration, s.max_samples, ns=ns)
        table.append(np.full(len(keys), slot, np.int64), keys, rows)

    def _fold_into(self, tables: dict, key, ns: bool, width: int, chunks: list, kind_names) -> tuple:
        """One append of all chunks of a time type: each compiled call gives up the GIL, and taking it
        back costs this thread and the worker a switch (up to the switch interval) whenever the worker is busy.
        Returns the (slots, keys, rows) appended, or () if none."""
        mine = [c for c in chunks if (c[1].dtype.kind == "i") == ns]
        if not mine:
            return ()
        if len(mine) == 1:
            slots, keys, rows = mine[0]
        else:
            slots, keys, rows = (np.concatenate([c[k] for c in mine]) for k in range(3))
        table = tables.get(key)
        if table is None:
            s = self.settings
            table = tables[key] = Histories(width, s.duration, s.max_samples, ns=ns)
        for slot in table.stale_slots(slots, keys):  # its clock went back (after a restart): the older timeline goes
            table.clear(slot)
            kind, names = kind_names
            if self.sink is not None and slot_name(names, slot) is not None:
                self.sink.forget(names[slot], kind)
                if kind == "pose":  # its segments' markers went with that timeline
                    self.sink.forget(names[slot], "start")
        table.append(slots, keys, rows)
        return slots, keys, rows

    def renumber_from(self, mode: str, track, t, seq: int):
        """The body's states from t on, after renumbering all its states in mode so that state t is seq (under lock):
        (keys, rows, the shift), or None if it has no state at or after t yet."""
        hist = self.estimates.get((mode, track.ns))
        if hist is None or hist.count(track.slot) == 0 or hist.keys(track.slot)[-1] < t:
            return None
        keys, rows = hist.keys(track.slot), hist.rows(track.slot)  # views into the table
        first = int(np.searchsorted(keys, t, "left"))
        shift = int(seq) - int(rows[first, EST_WIDTH - 1])
        rows[:, EST_WIDTH - 1] += shift
        return keys[first:].copy(), rows[first:].copy(), shift

    def clear_slot(self, slot: int) -> None:
        """Fold what is pending, then forget the slot in every table (the caller holds the service's lock)."""
        poses, estimates, names = self.take_pending()
        with self.lock:
            self.fold(poses, estimates, names)
            for table in (*self.poses.values(), *self.estimates.values()):
                table.clear(slot)
            self._started.discard(slot)
        if self.sink is not None and slot_name(names, slot) is not None:
            self.sink.forget(names[slot])

    def last_keys(self, timeout: float = -1) -> dict | None:
        """slot -> newest folded pose time; None if the histories stayed locked for timeout seconds."""
        if not self.lock.acquire(timeout=timeout):
            return None
        try:
            tables = list(self.poses.values())
            return {slot: t for table in tables for slot in range(table.slots) if (t := table.last_key(slot)) is not None}
        finally:
            self.lock.release()

    # -- what queries take (under lock) ------------------------------------------------
    def targets(self, track, what: str, opts: QueryOptions, default_mode: str):
        """(slice, None): the rows a state or pose query renders; (slice, present): the poses about an estimate's
        targets, and which of them are targets (with t=, the one nearest that instant answers)."""
        slot = track.slot
        if what == "state":
            hist = self.estimates.get((opts.mode or default_mode, track.ns))
            if hist is None or hist.count(slot) == 0:
                return slice(0, 0), None
            n = hist.count(slot)
            return (slice(n - 1, n) if opts.time is None else hist.select(slot, opts.time)), None
        poses = self.poses.get(track.ns)
        if poses is None or poses.count(slot) == 0:
            return slice(0, 0), (None if what == "pose" else np.zeros(0, bool))
        if opts.instant is not None and what == "estimate":
            margin = _margin(poses, slot, opts)
            sl = poses.select(slot, TimeRange(opts.instant - margin, opts.instant + margin))
        else:
            sl = slice(0, poses.count(slot)) if opts.time is None else poses.select(slot, opts.time)
        return sl, (None if what == "pose" else poses.rows(slot)[sl, 7] > 0)

    @staticmethod
    def reply_count(targets, opts: QueryOptions) -> int:
        """How many replies a body's targets render: counted before any is made, so that a query past the cap is
        refused without doing its work."""
        sl, present = targets
        if present is None:
            return sl.stop - sl.start
        return int(present.any()) if opts.instant is not None else int(np.count_nonzero(present))

    def snapshot(self, track, what: str, opts: QueryOptions, default_mode: str, targets, budget=np.inf):
        """Copy what a query needs out of the histories: (kind, keys, rows, extra) or None. targets: the body's, as
        targets() gave them; budget: the replies still wanted (the first in time order), so that a query with a
        limit does the work of those only."""
        slot = track.slot
        sl, present = targets
        if sl.stop <= sl.start:
            return None
        if what in ("state", "pose"):
            sl = slice(sl.start, int(min(sl.stop, sl.start + budget)))
            if what == "pose":
                poses = self.poses[track.ns]
                return ("pose", poses.keys(slot)[sl].copy(), poses.rows(slot)[sl].copy(), None)
            mode = opts.mode or default_mode
            hist = self.estimates[(mode, track.ns)]
            return ("state", hist.keys(slot)[sl].copy(), hist.rows(slot)[sl].copy(), mode)
        # estimate: the raw poses around the targets, re-estimated outside the lock
        poses = self.poses[track.ns]
        if opts.instant is None:
            margin = _margin(poses, slot, opts)
            start, end = (-np.inf, np.inf) if opts.time is None else (opts.time.start, opts.time.end)
            wanted = np.flatnonzero(present)
            if len(wanted) > budget:  # the poses past the last wanted target's reach change none of the wanted
                end = float(seconds(poses.keys(slot)[sl.start + wanted[int(budget) - 1]]))
            sl = poses.select(slot, TimeRange(start - margin, end + margin))
        return ("estimate", poses.keys(slot)[sl].copy(), poses.rows(slot)[sl].copy(), track.imu)


def _margin(poses, slot: int, opts: QueryOptions) -> float:
    """Seconds of poses each side of a re-estimate's targets that make their estimates what the whole history gives."""
    # poses past a window's reach change nothing, so the margin is generous: exactly one window left out, by
    # rounding, the pose on its edge (the first causal estimate of a range came out of one sample fewer)
    if opts.window is None and opts.window_samples is None:  # the service's smoother
        return opts.smoother_margin
    if opts.window_samples is None:
        return 1.5 * opts.window + sample_margin(poses.keys(slot), 2)
    return sample_margin(poses.keys(slot), 2 * opts.window_samples + 2)
