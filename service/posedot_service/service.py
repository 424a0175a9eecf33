"""The zenoh service: the parts wired together, and the threads that run them.

Threads: the worker (worker.py) takes the input from zenoh's channels (ingest),
decodes it (decoder), tracks its bodies (bodies), estimates (engine) and publishes
(outputs, ros2_output, as its group allows); another folds the histories (store);
another sends them to the disk writer's process (disk_process); two answer queries (queries, status).
Bodies, engines and the store's chunks are shared under `lock`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict, deque

import zenoh

from . import advanced
from .bodies import Bodies, Track
from .config import Settings
from .decoder import Decoder
from .disk_process import open_durable
from .engine import Engines
from .group import Group
from .ingest import InputQueue
from .logs import RateLimitedLog
from .outputs import StateOutputs
from .queries import Queries
from .restore import restore
from .ros2_output import Ros2Output
from .status import status_reply
from .store import Store
from .warmup import warm_up
from .watchdog import Watchdog
from .worker import WORKER_STAGES, Worker

log = logging.getLogger("posedot.service")
_FOLD_EVERY = 0.05  # seconds between history folds (on their own thread)
QUERY_THREADS = 2  # a long re-estimate leaves the other to answer


class Service(Worker):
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
        self.stages = dict.fromkeys(WORKER_STAGES + ("poses",), 0.0)  # the worker's seconds per stage, since start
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
        if s.ros2.publish or s.ros2.enabled:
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
            self._declared.append(z.declare_queryable(f"{self.prefix}/*/{what}", self.queries.on_query(what)))
        # @status on a path of its own: answered in zenoh's callback, whatever the query threads do
        self._declared.append(z.declare_queryable(f"{self.prefix}/@status", self.queries.on_status))
        self.outputs.declare_frames()
        self._token = z.liveliness().declare_token(f"{self.prefix}/@alive/{s.instance}")
        self.group.declare()
        if self.ros is not None:
            self._declared += [self.ros.node_token(), *self.ros.input_tokens()]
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
        if len(self.input) and self.warm.is_set():  # warm just after the worker left
            self.work_off_queue()
        if len(self.input):  # stopped while compiling: waiting minutes for the kernels would outlast a supervisor's patience
            log.warning("stopped while warming up: %d queued samples not estimated", len(self.input))
        if self.warm.is_set():  # else flushing would compile the kernels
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
            self.group.discover()  # before any input: which bodies are this instance's
        except Exception:  # noqa: BLE001 - the liveliness subscriber still brings the members
            log.exception("group members not asked for")
        try:
            if self.disk is not None:  # the history read back before the worker takes input: its times come first
                restore(self.disk_file, self.bodies, self.store, self.lock, self.counters, self.settings.estimator)
        except Exception:  # noqa: BLE001 - what could not be read back is lost, the service goes on
            self.counters["history_restore_errors"] += 1
            log.exception("history not fully read back from disk")
        finally:
            self.warm.set()
        log.info("kernels ready in %.1f s", time.monotonic() - started)
        span = self.settings.estimator.span("centered")
        span = span if span == span else 0.0  # NaN for a window of samples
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
