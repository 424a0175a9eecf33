"""The zenoh service: the parts wired together, and the threads that run them.

Threads: the worker takes the input from zenoh's channels (ingest), decodes it
(decoder), tracks its bodies (bodies), estimates (engine) and publishes (outputs,
ros2_output); another folds the histories (store); another answers queries
(queries, status). Bodies, engines and the store's chunks are shared under `lock`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict, deque

import numpy as np
import zenoh

import posedot
from posedot.multistream import rejection

from . import advanced
from .bodies import Bodies, Track
from .config import Settings
from .decoder import Decoder
from .disk_writer import open_durable, restore
from .engine import Engines
from .group import Group
from .ingest import InputQueue
from .logs import RateLimitedLog
from .outputs import StateOutputs
from .queries import Queries, rows_to_estimates
from .ros2_output import Ros2Output
from .status import status_reply
from .store import EST_WIDTH, POSE_WIDTH, Store
from .warmup import warm_up
from .watchdog import Watchdog

log = logging.getLogger("posedot.service")
_FOLD_EVERY = 0.05  # seconds between history folds (on their own thread)
_NAP_MIN, _NAP_BUSY, _NAP_SPARSE, _NAP_IDLE = 50e-6, 200e-6, 2e-3, 10e-3  # the worker's naps when it finds no input (s)
_CYCLE_BYTES = 256 * 1024  # payload bytes per worker cycle: ~4000 poses, or ~40 frames of 100 bodies
QUERY_THREADS = 2  # a long re-estimate leaves the other to answer


class Service:
    """posedot on a zenoh session. start() declares everything; stop() drains and undeclares."""

    def __init__(self, settings: Settings, session: zenoh.Session, stamped_by_zenoh: bool = False):
        self.settings = s = settings
        self.session = session
        self.prefix = s.output.prefix
        self.lock = threading.Lock()  # bodies, engines and the store's chunks (the worker); taken before store.lock
        self.counters = defaultdict(int)  # dropped_queue, rejected_body_samples, malformed, ...
        self._log = RateLimitedLog(s.watchdog.log_lines_per_s)
        self.input = InputQueue(s.queue.size, s.queue.policy == "block", s.queue.max_bytes, s.input.max_payload)
        self.bodies = Bodies(s, self.counters, self._log, self._new_body)
        self.decoder = Decoder(s, self.bodies, self.counters, self._log)
        self.engines = Engines(s.estimator)
        self.outputs = StateOutputs(s, session, self.bodies, stamp=not stamped_by_zenoh)
        self.ros: Ros2Output | None = None
        self.store = Store(s.history, names=lambda: [t.name if t else None for t in self.bodies.by_slot])
        self.disk, self.disk_file = None, None  # the DiskWriter (durable history) and its DiskHistory, if any
        self.watchdog = Watchdog(s.watchdog.stall_timeout, self._fail)
        self.queries = Queries(s, self.bodies, self.store, self.lock, self.status, self.watchdog)
        self.group = Group(s, session, self.bodies, self.counters)
        self.queries.answers = self.group.answers
        self.on_failure = None  # called with the reason once the service is unhealthy (posedot serve exits then)
        self.latency: deque = deque(maxlen=100_000)  # seconds from a sample's arrival to the last put of the cycle that took it
        self.arrival: deque = deque(maxlen=100_000)  # each of those samples' arrival (wall time)
        self.started = time.time()
        self._put_done: float | None = None  # when the current cycle's last put (zenoh, frame or ROS 2) returned
        self._next_idle_check = 0.0
        self._subscribers: list = []
        self._declared: list = []
        self._threads: list[threading.Thread] = []
        self._running = threading.Event()
        self._token = None  # the liveliness token, withdrawn when unhealthy
        self.warm = threading.Event()  # the kernels are compiled: estimation may start
        self._join_timer: threading.Timer | None = None  # joins the group once the windows have filled

    # -- lifecycle ------------------------------------------------------------
    def start(self) -> None:
        s, z = self.settings, self.session
        self.disk, self.disk_file = open_durable(s, self.counters)
        self.store.sink = self.disk
        threading.Thread(target=self._warm_up, name="posedot-warmup", daemon=True).start()
        if s.ros2.publish:
            self.ros = Ros2Output(s.ros2, z)
        self._running.set()
        supervised = [
            ("worker", self._work, (), lambda: True),  # beats at least every nap (10 ms)
            ("history", self._folder, (), lambda: True),
        ]
        supervised += [(f"query{k}", self.queries.run, (self._running, f"query{k}"), self.queries.has_work) for k in range(QUERY_THREADS)]
        if self.disk is not None:
            supervised.append(("disk", self.disk.run, (self._running, lambda: self.watchdog.beat("disk")), self.disk.has_work))
        self._threads = []
        for name, target, args, has_work in supervised:
            th = threading.Thread(target=target, args=args, name=f"posedot-{name}", daemon=True)
            self.watchdog.watch(name, th, has_work)
            self._threads.append(th)
        dog = threading.Thread(target=self.watchdog.run, args=(self._running,), name="posedot-watchdog", daemon=True)
        for th in [*self._threads, dog]:
            th.start()
        self._threads.append(dog)
        for kind, expr, encoding in self.decoder.inputs():
            sub = advanced.subscriber(z, expr, zenoh.handlers.FifoChannel(self.input.channel_size), s.input.advanced)
            self.input.add_input(kind, sub.handler, encoding)
            self._subscribers.append(sub)
        for what in ("state", "estimate", "pose"):
            self._declared.append(z.declare_queryable(f"{self.prefix}/*/{what}", self.queries.on_query))
        # @status on a path of its own: answered in zenoh's callback, whatever the query threads do
        self._declared.append(z.declare_queryable(f"{self.prefix}/@status", self.queries.on_status))
        self.outputs.declare_frames()
        self._token = z.liveliness().declare_token(f"{self.prefix}/@alive/{s.instance}")
        self.group.declare()
        if self.ros is not None:
            self._declared.append(self.ros.node_token())
        log.info("posedot %s: %s -> %s/<body>/state", s.instance, self.decoder.pose_expr, self.prefix)

    def stop(self) -> None:
        """Stop taking input, drain the queue, emit what is pending, undeclare everything."""
        if self._join_timer is not None:
            self._join_timer.cancel()
        self.group.leave()  # first: the others take this one's bodies over while it drains
        for d in self._subscribers:  # first: no new input
            d.undeclare()
        self._subscribers.clear()
        self._running.clear()
        self.queries.wake()
        for th in self._threads:
            th.join()
        with self.lock:
            for mode, slots, est in self.engines.flush():
                self._publish(mode, slots, est)
        self._fold_pending()
        if self.disk is not None:
            self.disk.finish()
        for d in self._declared:
            d.undeclare()
        self._withdraw_token()
        self.outputs.undeclare()
        for track in self.bodies.live():
            Ros2Output.undeclare(track)
        self._declared.clear()

    def status(self, since: float | None = None, lock_timeout: float | None = None) -> dict:
        """The @status reply (see status.status_reply)."""
        return status_reply(self, since, lock_timeout)

    @property
    def health(self) -> str:
        if self.watchdog.failure is not None:
            return f"unhealthy: {self.watchdog.failure}"
        return "ok" if self.warm.is_set() else "warming"

    def _warm_up(self) -> None:
        """Compiles the kernels (seconds on a cold cache) while zenoh and @status already run; input waits in the queue."""
        started = time.monotonic()
        try:
            warm_up()
        except Exception:  # noqa: BLE001 - a kernel that did not warm compiles at its first use instead
            log.exception("warm-up failed; kernels compile at first use")
        try:
            if self.disk is not None:  # the history read back before the worker takes input: its times come first
                restore(self.disk_file, self.bodies, self.store, self.lock, self.counters, self.settings.estimator.modes)
        except Exception:  # noqa: BLE001 - what could not be read back is lost, the service goes on
            self.counters["history_restore_errors"] += 1
            log.exception("history not fully read back from disk")
        finally:
            self.warm.set()
        log.info("kernels ready in %.1f s", time.monotonic() - started)
        e = self.settings.estimator
        span = e.window if e.window is not None else 0.0
        self._join_timer = threading.Timer(max(self.settings.group.join_after, 2 * span), self._join)
        self._join_timer.daemon = True
        self._join_timer.start()

    def _join(self) -> None:
        if self._running.is_set() and self.watchdog.failure is None:
            self.group.join()

    def _fail(self, reason: str) -> None:
        """Unhealthy: said in @status, the liveliness token withdrawn, the owner told (posedot serve exits)."""
        self._withdraw_token()
        if self.on_failure is not None:
            self.on_failure(reason)

    def _withdraw_token(self) -> None:
        self.group.leave()
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()

    def _new_body(self, track: Track) -> None:
        self.group.new_body(track.slot)
        self.outputs.add_body(track)
        if self.ros is not None:
            self.ros.declare(track)
        log.info("new body %s", track.name)

    # -- estimation worker ----------------------------------------------------------
    def _work(self) -> None:
        """Takes the input from zenoh's channels and estimates it, in bounded cycles, until stopped and drained.

        With nothing to do it naps: from 50 µs, doubling, up to a tenth of the time
        between cycles (0.2 to 2 ms), and up to 10 ms after a second without input.
        zenoh's channels have no wait for any of several.
        """
        q = self.input
        stamp_id = self.session.new_timestamp().get_id()
        nap, last_input, period = _NAP_MIN, time.monotonic(), 1.0
        beat = self.watchdog.beat
        while True:
            beat("worker")
            stopping = not self._running.is_set()  # read before taking: stop() undeclares the subscribers first
            taken, dropped, oversized = q.take(stamp_id)
            if dropped:
                self.counters["dropped_queue"] += dropped
            if oversized:
                self.counters["oversized"] += oversized
            if not self.warm.is_set():  # kernels still compiling: the input waits in the (bounded) queue
                self.warm.wait(_NAP_IDLE)
                continue
            items = q.get_batch(_CYCLE_BYTES)  # bounded cycles: a backlog is worked off in steps
            if items:
                with self.lock:  # status() reads the latency deques under it too
                    done = self._safe_cycle(items)
                    arrivals = [item[4] for item in items]
                    self.latency.extend(done - a for a in arrivals)
                    self.arrival.extend(arrivals)
                now = time.monotonic()
                period += 0.1 * (min(now - last_input, 1.0) - period)  # between cycles, smoothed
                nap, last_input = _NAP_MIN, now
                continue
            if taken:
                continue
            if self.group.pending():  # membership and handovers move on without input too
                with self.lock:
                    self.group.poll(self._republish)
            if stopping:
                return  # the subscribers are gone, and everything they held is estimated
            time.sleep(nap)
            # naps of at most a tenth of the input's period (0.2 to 2 ms): a sparse stream costs few wake-ups
            idle = time.monotonic() - last_input
            nap = min(2 * nap, _NAP_IDLE if idle > 1.0 else min(max(0.1 * period, _NAP_BUSY), _NAP_SPARSE))

    def _safe_cycle(self, items: list) -> float:
        """A cycle whose failure costs its samples (counted), never the worker: decoding faults cost only
        their own sample (decoder), so this catches what estimation or publishing could raise."""
        try:
            return self._cycle(items)
        except Exception as exc:  # noqa: BLE001
            self.counters["failed_cycles"] += 1
            self.counters["lost_in_failed_cycles"] += len(items)
            self._log.warning("worker", "failed_cycle", f"a cycle of {len(items)} samples failed, {type(exc).__name__}: {exc}")
            log.debug("cycle failed", exc_info=True)
            return time.time()

    def _cycle(self, items: list) -> float:
        """Decode a batch of input samples and estimate all of them, whatever their bodies.

        Returns when the cycle's last put returned (its end, if it put nothing): where its samples' latency ends.
        """
        self._put_done = None
        self.outputs.poll_matching(time.monotonic())  # before publishing, even after idling; a pass reads 32 keys a cycle
        self.group.poll(self._republish)
        chunks = self.decoder.decode(items)
        for ns in (False, True):
            if chunks[ns]:
                parts = chunks[ns] if len(chunks[ns]) > 1 else None
                if parts is None:
                    slots, t, P, Q, valid = chunks[ns][0]
                else:
                    slots, t, P, Q, valid = (np.concatenate([c[k] for c in parts]) for k in range(5))
                self._estimate(slots, t, P, Q, valid)
        done = self._put_done or time.time()
        self.bodies.after_cycle(time.monotonic(), done)
        if done >= self._next_idle_check:
            self._next_idle_check = done + 1.0
            self._evict_idle(done)
        return done

    def _evict_idle(self, now: float) -> None:
        """Bodies without a sample for [history] idle_timeout: their pending estimates out, then forgotten with their history."""
        for track in self.bodies.idle(now, self.settings.history.idle_timeout):
            slot = np.array([track.slot], np.int64)
            for mode in self.settings.estimator.modes:
                if track.ns is not None:
                    engine = self.engines.get(mode, track.ns, len(self.bodies))
                    kd = np.int64 if track.ns else np.float64
                    out, est, _ = engine.push(slot, np.zeros(1, kd), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool))
                    self._publish(mode, out, est)  # a gap: its pending centred estimates
                    engine.reset_slot(track.slot)
            self.store.clear_slot(track.slot)
            self.group.forget(track.slot)
            self.outputs.remove_body(track)
            Ros2Output.undeclare(track)
            self.bodies.evict(track)
            self.counters["evicted_bodies"] += 1
            log.info("body %s evicted: no sample for %g s", track.name, self.settings.history.idle_timeout)

    def _estimate(self, slots, t, P, Q, valid) -> None:
        for k, mode in enumerate(self.settings.estimator.modes):
            out_slots, est, codes = self.engines.get(mode, t.dtype.kind == "i", len(self.bodies)).push(slots, t, P, Q, valid)
            self._publish(mode, out_slots, est)
            if k == 0:
                first_codes = codes  # every mode sees the same samples and rejects the same
        self._account(slots, t, P, Q, valid, first_codes)  # once, after every put: the puts wait for nothing it does

    def _publish(self, mode: str, slots: np.ndarray, est: posedot.Estimates) -> None:
        """Puts each estimate where someone listens, and keeps it for the history."""
        if len(est) == 0:
            return
        bodies = self.bodies
        bodies.estimated += np.bincount(slots, minlength=len(bodies.estimated))  # np.add.at costs ~9 µs a call
        seq = bodies.sequence(mode, slots)
        allowed = self.group.allowed(mode, slots, est.t, seq)
        if self.outputs.publish(mode, slots, est, seq, allowed):
            self._put_done = time.time()
        if self.ros is not None and mode == self.settings.estimator.modes[0]:
            ros = est if allowed is None else est.take(np.flatnonzero(allowed))
            self.ros.publish([bodies.by_slot[b] for b in (slots if allowed is None else slots[allowed]).tolist()], ros)
            self._put_done = time.time()
        self.store.add_estimates(mode, slots, est, seq)

    def _account(self, slots, t, P, Q, valid, codes) -> None:
        """Rejections per body and reason; the accepted poses (and dropouts) into the raw history."""
        if valid.all() and not codes.any():  # the usual cycle: every pose accepted
            rows = np.empty((len(t), POSE_WIDTH))
            rows[:, :3] = P
            rows[:, 3:7] = Q / np.sqrt((Q * Q).sum(axis=1))[:, None]
            rows[:, 7] = 1.0
            self.store.add_poses(slots, t, rows)
            return
        norm = np.linalg.norm(Q, axis=1)
        by_slot = self.bodies.by_slot
        for i in np.flatnonzero(codes):
            track = by_slot[slots[i]]
            reason, msg = rejection(codes[i], t[i], P[i], Q[i])
            track.rejected[reason] += 1
            self._log.warning(self.settings.input.key.replace("{body}", track.name), reason, f"t={t[i]}: {msg}")
        keep = codes == 0
        rows = np.full((int(keep.sum()), POSE_WIDTH), np.nan)
        good = valid[keep]
        rows[good, :3] = P[keep][good]
        rows[good, 3:7] = (Q[keep] / np.where(norm[keep] > 0, norm[keep], 1.0)[:, None])[good]
        rows[good, 7] = 1.0
        self.store.add_poses(slots[keep], t[keep], rows)

    def _republish(self, slot: int, mode: str, t, seq: int) -> bool:
        """A body taken over at state t (numbered seq by its old owner): its history renumbered to agree, and its
        states from t on put. False while this instance has not yet made state t."""
        track, store = self.bodies.by_slot[slot], self.store
        poses, estimates, names = store.take_pending()  # the worker holds the service's lock already
        with store.lock:
            store.fold(poses, estimates, names)
            got = store.renumber_from(mode, track, t, seq)
        if got is None:
            return False
        self.bodies.shift_sequence(mode, slot, got[2])
        keys, rows = got[0], got[1]
        if len(keys):
            est = rows_to_estimates(keys, rows, self.settings.estimator, mode)
            self.outputs.publish(mode, np.full(len(keys), slot, np.int64), est, rows[:, EST_WIDTH - 1].astype(np.int64))
        return True

    # -- history folds ------------------------------------------------------------------
    def _folder(self) -> None:
        """Folds the worker's chunks into the histories, off the worker's thread."""
        while self._running.is_set():
            self.watchdog.beat("history")
            time.sleep(_FOLD_EVERY)
            try:
                self._fold_pending()
            except Exception:  # noqa: BLE001 - a dead folder would silently stop every history fold
                self.counters["fold_errors"] += 1
                log.exception("history fold failed; its chunks are lost, folding goes on")

    def _fold_pending(self) -> None:
        store = self.store
        with self.lock:  # take the chunks, and the history lock before anyone else can: order kept
            poses, estimates, names = store.take_pending()
            store.lock.acquire()
        try:
            store.fold(poses, estimates, names)
        finally:
            store.lock.release()
