"""Queries: the answers, and the conversions between history rows and estimates (their parameters: query_options)."""

from __future__ import annotations

import json
import logging
import math
import queue

import numpy as np
import zenoh

import posedot
from posedot.regression import N_OUT
from posedot.timebase import seconds

from . import wire
from .config import Settings
from .query_options import QueryLimit, QueryOptions, check_parameters
from .timerange import parse_time

log = logging.getLogger("posedot.service")
_MSGPACK = zenoh.Encoding(wire.MSGPACK)
_JSON = zenoh.Encoding.APPLICATION_JSON
MAX_WAITING = 64  # queries waiting for a thread; past that, a reply_err


def rows_to_estimates(keys, rows, estimator, mode) -> posedot.Estimates:
    return posedot.Estimates.from_rows(
        keys, rows[:, N_OUT + 1 : N_OUT + 4], rows[:, N_OUT + 4 : N_OUT + 8], rows[:, :N_OUT], rows[:, N_OUT].astype(np.int64),
        estimator.span(mode), mode, estimator.window_samples or 0, method=estimator.method,
    )


class Queries:
    """Answers `<prefix>/<body>/{state,estimate,pose}` on a small pool of threads, and `<prefix>/@status` at once.

    zenoh's query callback only enqueues (a bounded queue: past it, a reply_err says
    so); @status is answered in the callback itself, so no query load delays it.
    """

    def __init__(self, settings: Settings, bodies, store, lock, status, watchdog=None):
        self.settings = settings
        self.prefix = settings.output.prefix
        self.bodies = bodies
        self.store = store
        self._lock = lock  # the service's: bodies and the store's chunks
        self._status = status  # (since, lock_timeout) -> the @status reply
        self._watchdog = watchdog  # told of each thread's progress, and of its waits for work
        self._queue: queue.Queue = queue.Queue()  # bounded in on_query; None wakes a thread to stop
        self.answers = lambda body: True  # this instance answers the body's queries (its group's owner)

    def has_work(self) -> bool:
        return not self._queue.empty()

    def on_query(self, what: str):
        """zenoh's callback of the `<prefix>/*/<what>` queryable. Each answers for its own kind under its own keys,
        so that a wildcard (`posedot/**`, `posedot/b/*`) gets the states, the poses and the re-estimates apart."""
        def enqueue(query: zenoh.Query) -> None:
            if self._queue.qsize() >= MAX_WAITING:
                query.reply_err(f"posedot: too many queries in progress ({MAX_WAITING} waiting), try again")
                return
            self._queue.put((what, query))
        return enqueue

    def on_status(self, query: zenoh.Query) -> None:
        """@status, in zenoh's callback: within 100 ms even while the worker holds the lock (then marked busy)."""
        try:
            text = query.parameters.get("since")
            try:
                check_parameters(query.parameters, "@status")
                since = _since(text)
            except ValueError as exc:
                query.reply_err(f"posedot: {query.selector}: {exc}")
                return
            query.reply(str(query.key_expr), json.dumps(self._status(since, 0.05)), encoding=_JSON)
        except Exception as exc:  # noqa: BLE001 - zenoh's thread must get its callback back
            log.exception("@status failed")
            query.reply_err(f"posedot: internal error answering @status: {exc}")

    def wake(self) -> None:
        """Wakes the threads blocked in run(), one after another, so that they see running cleared."""
        self._queue.put(None)

    def run(self, running, name: str = "query") -> None:
        """Answers until running is cleared (and wake() called), then refuses what is left.

        Blocks while there is nothing to answer: a timed wait would take the GIL from
        the busy worker every time it expires. Idle, it has no work, so the watchdog expects no beat.
        """
        dog = self._watchdog
        while True:
            if dog is not None:
                dog.waiting(name)
            item = self._queue.get()
            if dog is not None:
                dog.beat(name)
            if item is None or not running.is_set():
                self._refuse_rest(item)
                return
            what, query = item
            try:
                self._reply(what, query, beat=(lambda: dog.beat(name)) if dog is not None else (lambda: None))
            except Exception as exc:  # noqa: BLE001 - a bad query must not stop the service
                log.exception("query %s failed", query.selector)
                query.reply_err(f"posedot: internal error answering {query.selector}: {exc}")
            finally:
                query.drop()

    def _refuse_rest(self, item) -> None:
        """Stopping: this query (if any) and every one waiting get a reply_err; then the next thread is woken to stop."""
        while True:
            if item is not None:
                item[1].reply_err("posedot: shutting down")
                item[1].drop()
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        self._queue.put(None)

    def _reply(self, what: str, query: zenoh.Query, beat=lambda: None) -> None:
        """Counts the replies before making any (past the cap: one reply_err, no work), then renders body by body,
        beating the watchdog after each: a query over many bodies is long, not stalled."""
        try:
            check_parameters(query.parameters, what)
            opts = QueryOptions.parse(query.parameters, self.settings, what)
        except ValueError as exc:
            query.reply_err(f"posedot: {query.selector}: {exc}")
            return
        replies = []
        try:
            for track, data in self._snapshots(query, what, opts):
                replies.extend(self._render(track, what, data, opts))
                beat()
        except QueryLimit as exc:
            query.reply_err(f"posedot: {query.selector}: {exc}")
            return
        for k, payload in replies[: opts.limit]:
            query.reply(k, payload, encoding=_MSGPACK)

    def _snapshots(self, query, what: str, opts: QueryOptions) -> list:
        """[(track, data)] of the bodies the query names, copied out of the store after folding what is pending: only
        as much as the first opts.limit replies need. QueryLimit past the cap."""
        store = self.store
        with self._lock:
            poses, estimates, names = store.take_pending()
            tracks = [t for b, t in self.bodies.tracks.items()
                      if self.answers(b) and query.key_expr.intersects(zenoh.KeyExpr(f"{self.prefix}/{b}/{what}"))]
            store.lock.acquire()
        try:
            store.fold(poses, estimates, names)
            mode = self.settings.estimator.modes[0]
            targets = [store.targets(track, what, opts, mode) for track in tracks]
            counts = [store.reply_count(t, opts) for t in targets]
            if sum(counts) > opts.cap:
                raise QueryLimit(f"it matches {sum(counts)} replies, over the server's cap of {opts.cap}; "
                                 f"narrow _time or ask with limit=N (N <= {opts.cap})")
            out, budget = [], opts.limit
            for track, where, count in zip(tracks, targets, counts):
                if budget > 0 and count > 0:
                    out.append((track, store.snapshot(track, what, opts, mode, where, budget)))
                    budget -= count
            return out
        finally:
            store.lock.release()

    def _render(self, track, what: str, data, opts: QueryOptions) -> list:
        kind, keys, rows, extra = data
        out_key = f"{self.prefix}/{track.name}/{what}"
        if kind == "pose":
            res = []
            for i in range(len(keys)):
                t = keys[i].item()
                msg = {("t_ns" if isinstance(t, int) else "t"): t, "valid": bool(rows[i, 7] > 0)}
                if rows[i, 7] > 0:
                    msg["p"], msg["q"] = rows[i, :3].tolist(), rows[i, 3:7].tolist()
                res.append((out_key, wire.dumps(msg)))
            return res
        if kind == "state":
            est = rows_to_estimates(keys, rows, self.settings.estimator, extra)
            reading = track.imu.measure(est) if track.imu is not None else None
            seq = rows[:, N_OUT + 8].astype(np.int64)
            return [(out_key, payload) for payload in wire.pack_states_many(est, [track.tail] * len(est), reading, seq)]
        return self._reestimate(track, keys, rows, extra, opts, out_key)

    def _reestimate(self, track, keys, rows, imu, opts: QueryOptions, out_key: str) -> list:
        present = rows[:, 7] > 0
        if present.sum() == 0:
            return []
        span = float(seconds(keys[-1:])[0] - seconds(keys[:1])[0])
        cap = self.settings.history.max_reestimate_span
        if span > cap:
            raise QueryLimit(f"the range holds {span:.1f} s of poses, over the server's max_reestimate_span of {cap:g} s; narrow _time")
        q = np.where(present[:, None], rows[:, 3:7], [1.0, 0, 0, 0])
        e = self.settings.estimator
        own = e.method == opts.method
        if opts.method == "smoother":
            how = e.window_kwargs() if own else {"method": "smoother"}
        else:
            how = {"window": opts.window, "window_samples": opts.window_samples}
        est = posedot.estimate(keys, np.nan_to_num(rows[:, :3]), q, **how, mode=opts.est_mode, valid=present,
                               max_gap=e.max_gap if own else None, min_samples=e.min_samples if own else None)
        secs = seconds(keys)
        if opts.instant is not None:
            cand = np.flatnonzero(present)
            pick = cand[np.argmin(np.abs(secs[cand] - opts.instant))] if len(cand) else None
            idx = [] if pick is None else [int(pick)]
        elif opts.time is not None:
            idx = [i for i in np.flatnonzero(present) if opts.time.contains(secs[i])]
        else:
            idx = list(np.flatnonzero(present))
        sub = est.take(np.asarray(idx, dtype=np.int64))
        reading = imu.measure(sub) if imu is not None else None
        return [(out_key, payload) for payload in wire.pack_states_many(sub, [track.tail] * len(sub), reading)]


def _since(text):
    """@status's since= in seconds, or None."""
    try:
        since = parse_time(text) if text else None
        if since is not None and not math.isfinite(since):
            raise ValueError(f"{text!r} is not a finite time")
    except ValueError as exc:
        raise ValueError(f"since: {exc}") from None
    return since
