"""The zenoh service: ingest poses, estimate per body, publish, answer queries.

Threads: one worker takes the input from zenoh's channels, estimates and publishes;
one folds histories; one answers queries (zenoh's query callback only enqueues).
Body state is shared under a lock.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections import defaultdict, deque

import numpy as np
import zenoh

import posedot
import posedot.quaternion
from posedot.errors import InvalidPose
from posedot.multistream import MultiStreamingEstimator, rejection
from posedot.regression import N_OUT, OUT_VALID, OUTPUTS

from . import fastwire, ros2, wire
from .bodies import FrameLayout, SlotBytes, Track
from .config import Settings
from .history import Histories
from .ingest import Columns, InputQueue
from .logs import RateLimitedLog
from .queries import QueryOptions, key_to_s, rows_to_estimates, sample_margin
from .status import percentiles
from .timerange import TimeRange, parse_time
from .warmup import warm_up

log = logging.getLogger("posedot.service")
_MSGPACK = zenoh.Encoding(wire.MSGPACK)
_JSON = zenoh.Encoding.APPLICATION_JSON
_EST_WIDTH = N_OUT + 1 + 7  # solved row, n, p, q
_POSE_WIDTH = 8  # p, q, present
_FOLD_EVERY = 0.05  # seconds between history folds (on their own thread)
# A new publisher's matching status can read False until zenoh has exchanged interests
# with the network (about one round trip to the router): it is
# taken as matched until it first reads True, or for this long.
_MATCH_GRACE = 0.5
_MATCH_POLL = 0.1  # seconds between reads of the matching status (about a new subscriber's delay)
_MATCH_BATCH = 32  # matching statuses read per worker cycle
_NAP_MIN, _NAP_BUSY, _NAP_SPARSE, _NAP_IDLE = 50e-6, 200e-6, 2e-3, 10e-3  # the worker's naps when it finds no input (s)
_CYCLE_BYTES = 256 * 1024  # payload bytes per worker cycle: ~4000 poses, or ~40 frames of 100 bodies
_NO_P = [0.0, 0.0, 0.0]  # placeholders of a dropout's pose
_NO_Q = [1.0, 0.0, 0.0, 0.0]


class Service:
    """posedot on a zenoh session. start() declares everything; stop() drains and undeclares."""

    def __init__(self, settings: Settings, session: zenoh.Session, stamped_by_zenoh: bool = False):
        self.settings = settings
        self.session = session
        self._stamp = not stamped_by_zenoh  # otherwise each put gets a timestamp here
        s = settings
        self.prefix = s.output.prefix
        self._queue = InputQueue(s.queue.size, s.queue.policy == "block")
        self._queries: queue.Queue = queue.Queue(maxsize=1024)
        self._lock = threading.Lock()  # body state and engines (the worker)
        self._hist_lock = threading.Lock()  # the bodies' histories (the folder, queries); taken after _lock
        self._tracks: dict[str, Track] = {}
        self._by_slot: list[Track] = []
        self._puts: list = []  # each slot's publisher.put, bound once: called per estimate
        self._engines: dict = {}  # (mode, ns) -> MultiStreamingEstimator over every body's slot
        self._pose_chunks: list = []  # accepted poses not yet folded into the bodies' histories
        self._est_chunks: dict = {}  # mode -> estimates not yet folded
        self._pose_history: dict = {}  # ns -> Histories of every body's raw poses (and dropouts)
        self._est_history: dict = {}  # (mode, ns) -> Histories of every body's estimates
        self._log = RateLimitedLog()
        self._subscribers: list = []
        self._declared: list = []
        self._threads: list[threading.Thread] = []
        self._running = threading.Event()
        self._started = time.time()
        self.counters = defaultdict(int)  # dropped_queue, rejected_body_samples, malformed, ...
        self._latency: deque = deque(maxlen=100_000)  # seconds from a sample's arrival to the last put of the cycle that took it
        self._arrival: deque = deque(maxlen=100_000)  # each of those samples' arrival (wall time)
        self._put_done: float | None = None  # when the current cycle's last put (zenoh, frame or ROS 2) returned
        # per body slot, arrays: a frame updates all its bodies at once
        cap = s.history.max_bodies
        self._received = np.zeros(cap, np.int64)
        self._estimated = np.zeros(cap, np.int64)
        self._published = np.zeros(cap, np.int64)  # estimates put, on the body's key or in a frame message
        self._queued_at = np.zeros(cap)  # arrival (wall time) of the body's last sample in this cycle
        self._latency_ms = np.full(cap, np.nan)  # of that sample, arrival to put
        self._rate_t0 = np.zeros(cap)
        self._rate_count = np.zeros(cap, np.int64)
        self._rate_hz = np.zeros(cap)
        self._matched = np.zeros(cap, bool)  # someone subscribes to the body's own state key
        self._grace: dict = {}  # slot (None: the frame publisher) -> until when it counts as matched
        self._next_match_poll = 0.0
        self._match_cursor = 0  # the next track whose matching status to read
        self._slot_ns = np.full(cap, -1, np.int8)  # the body's time type: 1 int ns, 0 float s, -1 not yet known
        self._key_slot: dict = {}  # input key -> slot, for bodies tracked (refused keys are not kept: random keys must not grow it)
        self._framed = np.zeros(cap, bool)  # it came in frames: its estimates go out in frame messages too
        self._frame_layouts: dict = {}
        self._has_imu = np.zeros(cap, bool)
        self._any_imu = False
        self._bytes = SlotBytes(cap)
        self._frame_pub = None
        self._frame_matched = False
        template = s.input.key
        self._body_chunk = template.split("/").index("{body}")
        # rmw_zenoh: <domain>/<topic>/<type>/<type hash>; Humble sends TypeHashNotSupported
        topic = s.ros2.pose_topic.strip("/")
        self._ros_expr = f"{s.ros2.domain}/{topic.replace('{body}', '*')}/{ros2.dds_type_name(ros2.POSE_STAMPED)}/*"
        self._ros_body_chunk = 1 + topic.split("/").index("{body}")
        self._input_expr = template.replace("{body}", "*")
        self._allow = set(s.input.bodies)

    # -- lifecycle ------------------------------------------------------------
    def start(self) -> None:
        s, z = self.settings, self.session
        warm_up()
        self._running.set()
        self._threads = [
            threading.Thread(target=self._work, name="posedot-estimate", daemon=True),
            threading.Thread(target=self._answer, name="posedot-query", daemon=True),
            threading.Thread(target=self._folder, name="posedot-history", daemon=True),
        ]
        for th in self._threads:
            th.start()
        inputs = [(0, self._input_expr, None)]
        if s.input.frame_key:
            inputs.append((1, s.input.frame_key, None))
        if s.ros2.enabled:
            inputs.append((2, self._ros_expr, "application/cdr"))
        for kind, expr, encoding in inputs:
            sub = z.declare_subscriber(expr, zenoh.handlers.FifoChannel(self._queue.channel_size))
            self._queue.add_input(kind, sub.handler, encoding)
            self._subscribers.append(sub)
        for what in ("state", "estimate", "pose"):
            self._declared.append(z.declare_queryable(f"{self.prefix}/*/{what}", self._on_query))
        self._declared.append(z.declare_queryable(f"{self.prefix}/@status", self._on_query))
        frame_key = s.output.frame_key.replace("{prefix}", self.prefix)
        if frame_key:
            self._frame_pub = z.declare_publisher(frame_key, encoding=_MSGPACK, congestion_control=self._congestion())
            self._frame_matched = True
            self._grace[None] = time.monotonic() + _MATCH_GRACE
        self._declared.append(z.liveliness().declare_token(f"{self.prefix}/@alive/{s.instance}"))
        if s.ros2.publish:
            self._ros_zid = str(z.info.zid())
            self._declared.append(z.liveliness().declare_token(ros2.node_token(s.ros2.domain, self._ros_zid, 0, s.ros2.node_name)))
        log.info("posedot %s: %s -> %s/<body>/state", s.instance, self._input_expr, self.prefix)

    def stop(self) -> None:
        """Stop taking input, drain the queue, emit what is pending, undeclare everything."""
        for d in self._subscribers:  # first: no new input
            d.undeclare()
        self._subscribers.clear()
        self._running.clear()
        for th in self._threads:
            th.join()
        with self._lock:
            for (mode, _), engine in self._engines.items():
                slots, est, _ = engine.flush()
                self._publish(mode, slots, est)
        self._fold_pending()
        for d in self._declared:
            d.undeclare()
        if self._frame_pub is not None:
            self._frame_pub.undeclare()
        for track in self._tracks.values():
            track.publisher.undeclare()
            for pub, token, _, _ in track.ros.values():
                token.undeclare()
                pub.undeclare()
        self._declared.clear()

    # -- zenoh callbacks ------------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            query.reply_err("posedot: too many queries in progress, try again")

    # -- estimation worker ----------------------------------------------------------
    def _work(self) -> None:
        """Takes the input from zenoh's channels and estimates it, in bounded cycles, until stopped and drained.

        With nothing to do it naps: from 50 µs, doubling, up to a tenth of the time
        between cycles (0.2 to 2 ms), and up to 10 ms after a second without input.
        zenoh's channels have no wait for any of several.
        """
        q = self._queue
        stamp_id = self.session.new_timestamp().get_id()
        nap, last_input, period = _NAP_MIN, time.monotonic(), 1.0
        while True:
            stopping = not self._running.is_set()  # read before taking: stop() undeclares the subscribers first
            taken, dropped = q.take(stamp_id)
            if dropped:
                self.counters["dropped_queue"] += dropped
            items = q.get_batch(_CYCLE_BYTES)  # bounded cycles: a backlog is worked off in steps
            if items:
                with self._lock:  # status() reads the latency deques under it too
                    done = self._cycle(items)
                    arrivals = [item[4] for item in items]
                    self._latency.extend(done - a for a in arrivals)
                    self._arrival.extend(arrivals)
                now = time.monotonic()
                period += 0.1 * (min(now - last_input, 1.0) - period)  # between cycles, smoothed
                nap, last_input = _NAP_MIN, now
                continue
            if taken:
                continue
            if stopping:
                return  # the subscribers are gone, and everything they held is estimated
            time.sleep(nap)
            # naps of at most a tenth of the input's period (0.2 to 2 ms): a sparse stream costs few wake-ups
            idle = time.monotonic() - last_input
            nap = min(2 * nap, _NAP_IDLE if idle > 1.0 else min(max(0.1 * period, _NAP_BUSY), _NAP_SPARSE))

    def _poll_matching(self, now: float) -> None:
        """Reads whether anyone subscribes to the next few state keys (zenoh's matching status, ~1 µs a key).

        On the worker, a few keys a cycle: on another thread each read can give up
        the GIL, and taking it back makes the busy worker wait. Polled, not listened
        to: a matching listener costs ~0.2 ms to declare, a stall when many bodies appear at once.
        """
        tracks = self._by_slot
        start = self._match_cursor
        end = min(len(tracks), start + _MATCH_BATCH)
        for track in tracks[start:end]:
            matching = track.publisher.matching_status.matching
            if not self._in_grace(track.slot, matching, now):
                self._matched[track.slot] = matching
        if end < len(tracks):
            self._match_cursor = end
            return
        self._match_cursor = 0
        self._next_match_poll = now + _MATCH_POLL
        if self._frame_pub is not None:
            matching = self._frame_pub.matching_status.matching
            if not self._in_grace(None, matching, now):
                self._frame_matched = matching

    def _in_grace(self, slot, matching: bool, now: float) -> bool:
        """Whether a publisher still counts as matched whatever its status (which turned True ends it)."""
        until = self._grace.get(slot)
        if until is None:
            return False
        if matching or now >= until:
            del self._grace[slot]
            return False
        return True

    def _congestion(self):
        return zenoh.CongestionControl.BLOCK if self.settings.output.congestion_control == "block" else zenoh.CongestionControl.DROP

    def _track(self, body: str, count: bool = True) -> Track | None:
        """The body's track, made on its first sample; None (counted, unless not count) if it is refused."""
        track = self._tracks.get(body)
        if track is not None:
            return track
        if self._allow and body not in self._allow:
            self.counters["ignored_body_samples"] += count
            return None
        s = self.settings
        if len(self._tracks) >= s.history.max_bodies:
            # counted per sample, logged per reason only: random keys must not grow any state
            self.counters["rejected_body_samples"] += count
            self._log.warning("bodies", "max_bodies", f"new body {body!r} rejected: max_bodies={s.history.max_bodies} reached")
            return None
        imu_cfg = s.imu.get(body, s.imu.get("*"))
        imu = posedot.VirtualImu(imu_cfg.lever_arm, imu_cfg.orientation, imu_cfg.gravity) if imu_cfg else None
        pub = self.session.declare_publisher(f"{self.prefix}/{body}/state", encoding=_MSGPACK, congestion_control=self._congestion())
        slot = len(self._tracks)
        track = Track(body, slot, imu, pub, wire.body_entry(body))
        # no subscriber, no put: estimates of frames then cost only the frame message
        self._matched[slot] = True
        self._grace[slot] = time.monotonic() + _MATCH_GRACE
        self._rate_t0[slot] = time.monotonic()
        self._has_imu[slot] = imu is not None
        self._any_imu |= imu is not None
        self._bytes.add(slot, wire.name_bytes(body), track.tail)
        if s.ros2.publish:
            self._declare_ros(track)
        self._tracks[body] = track
        self._by_slot.append(track)
        self._puts.append(pub.put)
        log.info("new body %s", body)
        return track

    def _cycle(self, items: list) -> float:
        """Decode a batch of input samples and estimate all of them, whatever their bodies.

        Returns when the cycle's last put returned (its end, if it put nothing): where its samples' latency ends.
        """
        self._put_done = None
        now = time.monotonic()
        if now >= self._next_match_poll:  # before publishing, even after idling; a pass reads 32 keys a cycle
            self._poll_matching(now)
        chunks: dict = {False: [], True: []}  # per time type: (slots, t, P, Q, valid) arrays, in arrival order
        xyzw = self.settings.input.quat_order == "xyzw"
        jsons = {e for e in {item[3] for item in items} if wire.is_json(e)}  # a cycle has one or two encodings
        plain = [k for k, item in enumerate(items) if item[0] == 0 and item[3] not in jsons]
        parsed = None
        if plain:  # single-pose msgpack messages, read in one compiled pass
            parsed = fastwire.parse_poses([items[k][2] for k in plain])
            if xyzw:
                p_Q = parsed[5][:, [3, 0, 1, 2]]
                p_Q[~parsed[6]] = (1.0, 0.0, 0.0, 0.0)
                parsed = (*parsed[:5], p_Q, parsed[6])
        if not (parsed is not None and len(plain) == len(items) and self._known_poses(items, parsed, chunks)):
            self._decode_each(items, plain, parsed, chunks, xyzw)
        self._estimate_chunks(chunks)
        done = self._put_done or time.time()
        self._after_cycle(time.monotonic(), done)
        return done

    def _decode_each(self, items: list, plain: list, parsed, chunks: dict, xyzw: bool) -> None:
        """The cycle's samples into chunks one by one (plain[k]: the k-th parsed row's item), in arrival order."""
        cols = {False: Columns(), True: Columns()}  # rows decoded one by one, not yet in chunks
        row_of = dict(zip(plain, range(len(plain))))
        ok, p_ns, p_tf, p_ti, p_P, p_Q, p_valid = parsed if parsed is not None else (None,) * 7
        for k, (kind, key, payload, encoding, queued_at) in enumerate(items):
            if kind == 1 and not wire.is_json(encoding):
                fast = fastwire.parse_frame(payload)
                if fast is not None and self._fast_frame(fast, queued_at, chunks, cols, xyzw):
                    continue
            elif kind == 0 and (j := row_of.get(k)) is not None and ok[j]:
                track = self._track(key.split("/")[self._body_chunk])
                if track is None:
                    continue
                self._key_slot[key] = track.slot
                self._received[track.slot] += 1
                self._queued_at[track.slot] = queued_at
                ns = bool(p_ns[j])
                t = int(p_ti[j]) if ns else float(p_tf[j])
                if self._same_time_type(track, ns, t):
                    valid = bool(p_valid[j])
                    cols[ns].add(track.slot, t, p_P[j] if valid else _NO_P, p_Q[j] if valid else _NO_Q, valid)
                continue
            body = key.split("/")[self._body_chunk if kind == 0 else self._ros_body_chunk] if kind != 1 else None
            try:
                if kind == 2:  # ROS 2 PoseStamped in CDR: stamp from the header, quaternion made wxyz
                    t, _, p, qv = ros2.decode_pose_stamped(payload)
                    entries = [(body, t, p, qv, True)]
                else:
                    obj = wire.loads(payload, encoding)
                    if kind == 0:
                        entries = [(body, t, p, qv, valid) for t, p, qv, valid in wire.decode_poses(obj)]
                    else:
                        t, found = wire.decode_frame(obj)
                        entries = [(name, t, p, qv, valid) for name, p, qv, valid in found]
                    if xyzw:  # the engines take wxyz
                        entries = [(n, t, p, qv if qv is None else [qv[3], qv[0], qv[1], qv[2]], v) for n, t, p, qv, v in entries]
            except InvalidPose as exc:
                self.counters["malformed"] += 1
                self._log.warning(key, exc.reason, str(exc))
                track = self._track(body) if body is not None else None
                if track is not None:  # counted on the body
                    self._received[track.slot] += 1
                    track.rejected[exc.reason] += 1
                continue
            for name, t, p, qv, valid in entries:
                track = self._track(name)
                if track is None:
                    continue
                self._received[track.slot] += 1
                self._queued_at[track.slot] = queued_at
                if kind == 1:
                    self._framed[track.slot] = True
                ns = isinstance(t, int)
                if not self._same_time_type(track, ns, t):
                    continue
                cols[ns].add(track.slot, t, p if valid else _NO_P, qv if valid else _NO_Q, valid)
        for ns in (False, True):
            cols[ns].move_to(chunks[ns], ns)

    def _estimate_chunks(self, chunks: dict) -> None:
        for ns in (False, True):
            if chunks[ns]:
                parts = chunks[ns] if len(chunks[ns]) > 1 else None
                if parts is None:
                    slots, t, P, Q, valid = chunks[ns][0]
                else:
                    slots, t, P, Q, valid = (np.concatenate([c[k] for c in parts]) for k in range(5))
                self._estimate(slots, t, P, Q, valid)

    def _known_poses(self, items, parsed, chunks: dict) -> bool:
        """A cycle of single-pose messages of bodies already seen, in their time type, into chunks at once.

        False (nothing done): something needs the one-by-one path (a new or refused
        body, a message fastwire declined, a time type that differs from the body's).
        """
        ok, p_ns, p_tf, p_ti, p_P, p_Q, p_valid = parsed
        if not ok.all():
            return False
        key_slot = self._key_slot
        try:
            slots = np.fromiter((key_slot[item[1]] for item in items), np.int64, len(items))
        except KeyError:
            return False
        if (self._slot_ns[slots] != p_ns).any():
            return False
        n = len(self._by_slot)
        self._received[:n] += np.bincount(slots, minlength=n)
        np.maximum.at(self._queued_at, slots, [item[4] for item in items])  # a body's latest sample sets it (repeated slots)
        for ns in (False, True):
            rows = p_ns == ns
            if rows.all():
                chunks[ns].append((slots, p_ti if ns else p_tf, p_P, p_Q, p_valid))
            elif rows.any():
                chunks[ns].append((slots[rows], (p_ti if ns else p_tf)[rows], p_P[rows], p_Q[rows], p_valid[rows]))
        return True

    def _set_time_type(self, track: Track, ns: bool) -> None:
        """Fixes the body's time type, by its first pose (the slot array lets a cycle check all bodies at once)."""
        track.ns = ns
        self._slot_ns[track.slot] = ns

    def _same_time_type(self, track: Track, ns: bool, t) -> bool:
        if track.ns is None:
            self._set_time_type(track, ns)
        elif track.ns != ns:
            track.rejected["time_type"] += 1
            unit = "integer nanoseconds (t_ns)" if track.ns else "float seconds (t)"
            self._log.warning(track.name, "time_type", f"timestamp {t!r} is not in {unit}, like the body's first pose")
            return False
        return True

    def _fast_frame(self, fast, queued_at: float, chunks: dict, cols: dict, xyzw: bool) -> bool:
        """A frame read by fastwire into chunks; False (nothing done) to decode it the generic way."""
        t, names_key, P, Q, valid = fast
        ns = isinstance(t, int)
        layout = self._frame_layouts.get((names_key, ns))
        if layout is None:
            layout = self._frame_layout(names_key, ns, t)
            if layout is None:
                return False
        c = self.counters
        if layout.ignored:
            c["ignored_body_samples"] += layout.ignored
        if layout.refused:
            c["rejected_body_samples"] += layout.refused
            self._log.warning("bodies", "max_bodies", f"frame bodies rejected: max_bodies={self.settings.history.max_bodies} reached")
        for track in layout.mismatched:
            self._same_time_type(track, ns, t)
        self._received[layout.counted] += 1
        self._queued_at[layout.counted] = queued_at
        if len(layout.slots):
            if layout.keep is not None:
                P, Q, valid = P[layout.keep], Q[layout.keep], valid[layout.keep]
            if xyzw:
                Q = Q[:, [3, 0, 1, 2]]
                Q[~valid] = (1.0, 0.0, 0.0, 0.0)
            for other in (False, True):  # arrival order is kept across decoders
                cols[other].move_to(chunks[other], other)
            chunks[ns].append((layout.slots, np.full(len(layout.slots), t, dtype=np.int64 if ns else np.float64), P, Q, valid))
        return True

    def _frame_layout(self, names_key: bytes, ns: bool, t) -> FrameLayout | None:
        names = fastwire.split_names(names_key)
        if names is None or len(set(names)) != len(names):
            return None  # the generic decoder reports it, or resolves duplicates as msgpack does
        if len(self._frame_layouts) >= 256:  # varying body lists: do not grow
            self._frame_layouts.clear()
        slots, keep, counted, mismatched = [], [], [], []
        ignored = refused = 0
        for i, name in enumerate(names):
            track = self._track(name, count=False)  # the caller counts every frame's, this one's too
            if track is None:
                if self._allow and name not in self._allow:
                    ignored += 1
                else:
                    refused += 1
                continue
            self._framed[track.slot] = True
            counted.append(track.slot)
            if track.ns is None:
                self._set_time_type(track, ns)
            if track.ns != ns:
                mismatched.append(track)
            else:
                slots.append(track.slot)
                keep.append(i)
        layout = FrameLayout(
            np.array(slots, np.int64), None if len(keep) == len(names) else np.array(keep, np.int64),
            np.array(counted, np.int64), ignored, refused, mismatched,
        )
        self._frame_layouts[(names_key, ns)] = layout
        return layout

    def _after_cycle(self, now: float, wall: float) -> None:
        n = len(self._tracks)
        queued = self._queued_at[:n]
        done = queued > 0
        self._latency_ms[:n][done] = (wall - queued[done]) * 1e3
        queued[:] = 0.0
        due = now - self._rate_t0[:n] >= 1.0
        if due.any():
            idx = np.flatnonzero(due)
            self._rate_hz[idx] = (self._received[idx] - self._rate_count[idx]) / (now - self._rate_t0[idx])
            self._rate_t0[idx] = now
            self._rate_count[idx] = self._received[idx]

    def _engine(self, mode: str, ns: bool) -> MultiStreamingEstimator:
        """The estimator of a mode and time type, with a slot for every body tracked so far."""
        engine = self._engines.get((mode, ns))
        bodies = len(self._by_slot)
        if engine is None:
            e = self.settings.estimator
            engine = self._engines[(mode, ns)] = MultiStreamingEstimator(
                max(8, bodies), **e.window_kwargs(), mode=mode, ns=ns,
                quat_order="wxyz", max_gap=e.max_gap, min_samples=e.min_samples,
            )
        elif engine.slots < bodies:  # grown with the bodies, not sized for max_bodies: growing copies every slot
            engine.add_slots(max(bodies, 2 * engine.slots) - engine.slots)
        return engine

    def _estimate(self, slots, t, P, Q, valid) -> None:
        for k, mode in enumerate(self.settings.estimator.modes):
            out_slots, est, codes = self._engine(mode, t.dtype.kind == "i").push(slots, t, P, Q, valid)
            self._publish(mode, out_slots, est)
            if k == 0:
                first_codes = codes  # every mode sees the same samples and rejects the same
        self._account(slots, t, P, Q, valid, first_codes)  # once, after every put: the puts wait for nothing it does

    def _account(self, slots, t, P, Q, valid, codes) -> None:
        """Rejections per body and reason; the accepted poses (and dropouts) into the raw history."""
        if valid.all() and not codes.any():  # the usual cycle: every pose accepted
            rows = np.empty((len(t), _POSE_WIDTH))
            rows[:, :3] = P
            rows[:, 3:7] = Q / np.sqrt((Q * Q).sum(axis=1))[:, None]
            rows[:, 7] = 1.0
            self._pose_chunks.append((slots, t, rows))
            return
        norm = np.linalg.norm(Q, axis=1)
        by_slot = self._by_slot
        for i in np.flatnonzero(codes):
            track = by_slot[slots[i]]
            reason, msg = rejection(codes[i], t[i], P[i], Q[i])
            track.rejected[reason] += 1
            self._log.warning(self.settings.input.key.replace("{body}", track.name), reason, f"t={t[i]}: {msg}")
        keep = codes == 0
        rows = np.full((int(keep.sum()), _POSE_WIDTH), np.nan)
        good = valid[keep]
        rows[good, :3] = P[keep][good]
        rows[good, 3:7] = (Q[keep] / np.where(norm[keep] > 0, norm[keep], 1.0)[:, None])[good]
        rows[good, 7] = 1.0
        self._pose_chunks.append((slots[keep], t[keep], rows))

    def _publish(self, mode: str, slots: np.ndarray, est: posedot.Estimates) -> None:
        """Puts each estimate on its body's key (if subscribed) and in its frame's message (if any)."""
        m = len(est)
        if m == 0:
            return
        by_slot = self._by_slot
        cap = len(self._estimated)
        self._estimated += np.bincount(slots, minlength=cap)  # np.add.at costs ~9 µs a call
        own = self._matched[slots]
        framed = self._framed[slots] & self._frame_matched
        sent = own | framed
        if sent.any():
            parts, part = self._messages(est, slots, np.flatnonzero(sent))
            stamp = self.session.new_timestamp if self._stamp else None
            mine = np.flatnonzero(own)
            if len(mine):
                flats = [flat.tobytes() for flat, _ in parts]  # bytes slices: plain copies, no numpy per message
                which, slot_of = part[mine].tolist(), slots[mine].tolist()
                if len(parts) == 1:
                    bounds = parts[0][1][mine, 1:3]
                else:
                    bounds = np.array([parts[w][1][i, 1:3] for w, i in zip(which, mine.tolist())])
                puts = self._puts
                if stamp is None and len(flats) == 1:  # the usual cycle
                    flat = flats[0]
                    for b, (a, z) in zip(slot_of, bounds.tolist()):
                        puts[b](flat[a:z])
                else:  # messages in several layouts (virtual IMUs), or stamped here
                    for w, b, (a, z) in zip(which, slot_of, bounds.tolist()):
                        if stamp is None:
                            puts[b](flats[w][a:z])
                        else:
                            puts[b](flats[w][a:z], timestamp=stamp())
            if framed.any():
                self._publish_frames(mode, est, np.flatnonzero(framed), parts, part, stamp)
            self._put_done = time.time()
            self._published += np.bincount(slots[sent], minlength=cap)
        if self.settings.ros2.publish and mode == self.settings.estimator.modes[0]:
            self._publish_ros([by_slot[b] for b in slots.tolist()], est)
            self._put_done = time.time()
        table = np.empty((m, _EST_WIDTH))  # built here, a little per cycle, so folds stay short
        for j, name in enumerate(OUTPUTS):
            table[:, 3 * j : 3 * j + 3] = getattr(est, name)
        table[:, OUT_VALID] = est.valid
        table[:, N_OUT] = est.n
        table[:, N_OUT + 1 : N_OUT + 4] = est.p
        table[:, N_OUT + 4 :] = est.q
        self._est_chunks.setdefault(mode, []).append((slots, est.t, table))

    def _messages(self, est, slots, rows: np.ndarray):
        """rows' frame entries and messages: ([(flat, at)] per layout, see fastwire.pack_messages; part).

        Rows are packed in time order, so that a frame's entries are adjacent;
        part[row] says which (flat, at) holds the row.
        """
        b = self._bytes
        part = np.zeros(len(est), np.int64)
        if not self._any_imu:  # one layout for all
            if len(rows) == len(est) and len(est) > 1 and (est.t[1:] >= est.t[:-1]).all():
                return [wire.pack_state_messages(est, rows, slots, b.table, b.name_at, b.tail_at)], part
        with_imu = self._has_imu[slots[rows]]
        by_time = lambda idx: idx[np.argsort(est.t[idx], kind="stable")]  # noqa: E731
        out = []
        plain = rows[~with_imu]
        if len(plain):
            out.append(wire.pack_state_messages(est, by_time(plain), slots, b.table, b.name_at, b.tail_at))
        for slot in np.unique(slots[rows[with_imu]]).tolist():
            idx = rows[with_imu][slots[rows[with_imu]] == slot]
            sub = est.take(idx)
            flat, at = wire.pack_state_messages(sub, np.arange(len(idx)), slots[idx], b.table, b.name_at, b.tail_at,
                                                self._by_slot[slot].imu.measure(sub))
            full = np.full((len(est), 3), -1, np.int64)
            full[idx] = at
            part[idx] = len(out)
            out.append((flat, full))
        return out, part

    def _publish_frames(self, mode: str, est, rows: np.ndarray, parts: list, part: np.ndarray, stamp) -> None:
        """One frame state message per time among rows: the bodies a frame brought, estimated together."""
        def entry(r):  # row r's name and message, in whichever packed part holds it
            flat, at = parts[part[r]]
            return flat[at[r, 0] : at[r, 2]].tobytes()

        t = est.t[rows]
        order = np.argsort(t, kind="stable")
        rows, t = rows[order], t[order]
        cuts = np.flatnonzero(t[1:] != t[:-1]) + 1
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(rows)]):
            head = wire.frame_head(t[a].item(), mode, b - a)
            group = rows[a:b]
            flat, at = parts[part[group[0]]]
            if (part[group] == part[group[0]]).all() and (at[group[1:], 0] == at[group[:-1], 2]).all():
                msg = head + flat[at[group[0], 0] : at[group[-1], 2]].tobytes()  # adjacent: one slice
            else:  # bodies with a virtual IMU have their own layout
                msg = head + b"".join(entry(r) for r in group.tolist())
            if stamp is None:
                self._frame_pub.put(msg)
            else:
                self._frame_pub.put(msg, timestamp=stamp())

    def _declare_ros(self, track: Track) -> None:
        """rmw_zenoh publishers (data key and graph token) for the body's ROS 2 topics."""
        r = self.settings.ros2
        z = self.session
        topics = [(ros2.TWIST_STAMPED, r.twist_topic), (ros2.ACCEL_STAMPED, r.accel_topic)]
        if track.imu is not None:
            topics.append((ros2.IMU, r.imu_topic))
        for msgtype, template in topics:
            entity = 1 + 3 * track.slot + len(track.ros)
            topic = template.replace("{body}", track.name)
            pub = z.declare_publisher(ros2.topic_key(r.domain, topic, msgtype), encoding=zenoh.Encoding.APPLICATION_CDR)
            token = z.liveliness().declare_token(ros2.publisher_token(r.domain, self._ros_zid, 0, entity, r.node_name, topic, msgtype))
            gid = bytes.fromhex(self._ros_zid.rjust(32, "0"))[:12] + entity.to_bytes(4, "little")
            track.ros[msgtype] = [pub, token, gid, 0]

    def _publish_ros(self, tracks: list, est: posedot.Estimates) -> None:
        """Each estimate as TwistStamped and AccelStamped (body frame), and Imu where configured."""
        r = self.settings.ros2
        ns_time = est.t.dtype.kind in "iu"
        now_ns = time.time_ns()
        for i, track in enumerate(tracks):
            if not est.valid[i] or not track.ros:
                continue
            t_ns = int(est.t[i]) if ns_time else int(round(float(est.t[i]) * 1e9))
            frame = r.frame_id.replace("{body}", track.name)
            messages = [
                (ros2.TWIST_STAMPED, ros2.encode_twist_stamped(t_ns, frame, est.v[i], est.omega[i])),
                (ros2.ACCEL_STAMPED, ros2.encode_accel_stamped(t_ns, frame, est.a[i], est.alpha[i])),
            ]
            if ros2.IMU in track.ros:
                one = est.take(slice(i, i + 1))
                reading = track.imu.measure(one)
                q_imu = posedot.quaternion.multiply(est.q[i], track.imu.orientation)
                messages.append((ros2.IMU, ros2.encode_imu(t_ns, f"{frame}_imu", q_imu, reading.gyro[0], reading.accel[0], est.sigma_omega[i] ** 2)))
            for msgtype, payload in messages:
                entry = track.ros[msgtype]
                entry[3] += 1
                entry[0].put(payload, attachment=ros2.attachment(entry[3], now_ns, entry[2]))

    def _folder(self) -> None:
        """Folds the worker's chunks into the histories, off the worker's thread."""
        while self._running.is_set():
            time.sleep(_FOLD_EVERY)
            try:
                self._fold_pending()
            except Exception:  # noqa: BLE001 - a dead folder would silently stop every history fold
                self.counters["fold_errors"] += 1
                log.exception("history fold failed; its chunks are lost, folding goes on")

    def _fold_pending(self) -> None:
        with self._lock:  # take the chunks, and the history lock before anyone else can: order kept
            poses, estimates = self._pose_chunks, self._est_chunks
            self._pose_chunks, self._est_chunks = [], {}
            self._hist_lock.acquire()
        try:
            self._fold(poses, estimates)
        finally:
            self._hist_lock.release()

    def _fold(self, pose_chunks: list, est_chunks: dict) -> None:
        """Move poses and estimates of past cycles into the bodies' bounded histories (under _hist_lock)."""
        for ns in (False, True):
            self._fold_into(self._pose_history, ns, ns, _POSE_WIDTH, pose_chunks)
            for mode, chunks in est_chunks.items():
                self._fold_into(self._est_history, (mode, ns), ns, _EST_WIDTH, chunks)

    def _fold_into(self, tables: dict, key, ns: bool, width: int, chunks: list) -> None:
        """One append of all chunks of a time type: each compiled call gives up the GIL, and taking it
        back costs this thread and the worker a switch (up to the switch interval) whenever the worker is busy."""
        mine = [c for c in chunks if (c[1].dtype.kind == "i") == ns]
        if not mine:
            return
        if len(mine) == 1:
            slots, keys, rows = mine[0]
        else:
            slots, keys, rows = (np.concatenate([c[k] for c in mine]) for k in range(3))
        self._history(tables, key, ns, width).append(slots, keys, rows)

    def _history(self, tables: dict, key, ns: bool, width: int) -> Histories:
        table = tables.get(key)
        if table is None:
            s = self.settings.history
            table = tables[key] = Histories(width, s.duration, s.max_samples, ns=ns)
        return table

    # -- queries ------------------------------------------------------------------------
    def _answer(self) -> None:
        while self._running.is_set():
            try:
                query = self._queries.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._reply(query)
            except Exception as exc:  # noqa: BLE001 - a bad query must not stop the service
                log.exception("query %s failed", query.selector)
                query.reply_err(f"posedot: internal error answering {query.selector}: {exc}")
            finally:
                query.drop()
        while True:  # refuse what is left
            try:
                self._queries.get_nowait().reply_err("posedot: shutting down")
            except queue.Empty:
                break

    def _reply(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if key == f"{self.prefix}/@status":
            text = query.parameters.get("since")
            try:
                since = parse_time(text) if text else None
                if since is not None and not math.isfinite(since):
                    raise ValueError(f"{text!r} is not a finite time")
            except ValueError as exc:
                query.reply_err(f"posedot: {query.selector}: since: {exc}")
                return
            query.reply(key, json.dumps(self.status(since)), encoding=_JSON)
            return
        what = key.rsplit("/", 1)[-1]
        params = query.parameters
        try:
            opts = QueryOptions.parse(params, self.settings)
        except ValueError as exc:
            query.reply_err(f"posedot: {query.selector}: {exc}")
            return
        with self._lock:
            poses, estimates = self._pose_chunks, self._est_chunks
            self._pose_chunks, self._est_chunks = [], {}
            bodies = [b for b in self._tracks if query.key_expr.intersects(zenoh.KeyExpr(f"{self.prefix}/{b}/{what}"))]
            tracks = [self._tracks[b] for b in bodies]
            self._hist_lock.acquire()
        try:
            self._fold(poses, estimates)
            work = [self._snapshot(track, what, opts) for track in tracks]
        finally:
            self._hist_lock.release()
        replies = []
        for body, data in zip(bodies, work):
            if data is None:
                continue
            replies.extend(self._render(body, what, data, opts))
        if len(replies) > opts.cap:
            query.reply_err(
                f"posedot: {query.selector} matches {len(replies)} replies, over the server's cap of {opts.cap}; "
                f"narrow _time or ask with limit=N (N <= {opts.cap})"
            )
            return
        for k, payload in replies[: opts.limit]:
            query.reply(k, payload, encoding=_MSGPACK)

    def _snapshot(self, track: Track, what: str, opts: "QueryOptions"):
        """Copy what a query needs out of the histories (under _hist_lock)."""
        slot = track.slot
        if what == "state":
            mode = opts.mode or self.settings.estimator.modes[0]
            hist = self._est_history.get((mode, track.ns))
            if hist is None or hist.count(slot) == 0:
                return None
            n = hist.count(slot)
            sl = slice(n - 1, n) if opts.time is None else hist.select(slot, opts.time)
            return ("state", hist.keys(slot)[sl].copy(), hist.rows(slot)[sl].copy(), mode)
        poses = self._pose_history.get(track.ns)
        if poses is None or poses.count(slot) == 0:
            return None
        if what == "pose":
            sl = slice(None) if opts.time is None else poses.select(slot, opts.time)
            return ("pose", poses.keys(slot)[sl].copy(), poses.rows(slot)[sl].copy(), None)
        # estimate: raw poses around the range, re-estimated outside the lock
        margin = opts.window if opts.window_samples is None else sample_margin(poses.keys(slot), opts.window_samples)
        if opts.instant is not None:
            rng = TimeRange(opts.instant - margin, opts.instant + margin)
        elif opts.time is not None:
            rng = TimeRange(opts.time.start - margin, opts.time.end + margin)
        else:
            rng = TimeRange()
        sl = poses.select(slot, rng)
        return ("estimate", poses.keys(slot)[sl].copy(), poses.rows(slot)[sl].copy(), track.imu)

    def _render(self, body: str, what: str, data, opts: "QueryOptions") -> list:
        kind, keys, rows, extra = data
        out_key = f"{self.prefix}/{body}/{what}"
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
            track = self._tracks[body]
            reading = track.imu.measure(est) if track.imu is not None else None
            return [(f"{self.prefix}/{body}/state", payload) for payload in wire.pack_states_many(est, [track.tail] * len(est), reading)]
        # re-estimate
        present = rows[:, 7] > 0
        if present.sum() == 0:
            return []
        q = np.where(present[:, None], rows[:, 3:7], [1.0, 0, 0, 0])
        est = posedot.estimate(keys, np.nan_to_num(rows[:, :3]), q, window=opts.window, window_samples=opts.window_samples,
                               mode=opts.est_mode, valid=present, max_gap=self.settings.estimator.max_gap)
        secs = key_to_s(keys)
        if opts.instant is not None:
            cand = np.flatnonzero(present)
            pick = cand[np.argmin(np.abs(secs[cand] - opts.instant))] if len(cand) else None
            idx = [] if pick is None else [int(pick)]
        elif opts.time is not None:
            idx = [i for i in np.flatnonzero(present) if opts.time.contains(secs[i])]
        else:
            idx = list(np.flatnonzero(present))
        sub = est.take(np.asarray(idx, dtype=np.int64))
        reading = extra.measure(sub) if extra is not None else None
        return [(out_key, payload) for payload in wire.pack_states_many(sub, [wire.body_entry(body)] * len(sub), reading)]

    # -- status -----------------------------------------------------------------------
    def status(self, since: float | None = None) -> dict:
        """The @status reply; the processing latency of the last 100k samples, or of those that arrived since then (Unix s)."""
        s = self.settings
        with self._hist_lock:  # newest folded pose of each body
            tables = list(self._pose_history.values())
            last_t = {slot: t for table in tables for slot in range(table.slots) if (t := table.last_key(slot)) is not None}
        with self._lock:
            bodies = {
                name: {
                    "received": int(self._received[tr.slot]),
                    "rejected": dict(tr.rejected),
                    "estimated": int(self._estimated[tr.slot]),
                    "published": int(self._published[tr.slot]),
                    "last_t": last_t.get(tr.slot),
                    "rate_hz": round(float(self._rate_hz[tr.slot]), 3),
                    "latency_ms": None if np.isnan(self._latency_ms[tr.slot]) else round(float(self._latency_ms[tr.slot]), 3),
                    "pending": {m: e.pending(tr.slot) if tr.slot < e.slots else 0 for (m, ns), e in self._engines.items() if ns == tr.ns},
                }
                for name, tr in self._tracks.items()
            }
            lat, arrival = list(self._latency), list(self._arrival)  # copies: the worker waits for this lock
        lat, arrival = np.array(lat), np.array(arrival)
        if since is not None:
            lat, arrival = lat[arrival >= since], arrival[arrival >= since]
        return {
            "instance": s.instance,
            "uptime_s": round(time.time() - self._started, 3),
            "config": {
                "input": s.input.key,
                "frame_key": s.input.frame_key,
                "output": f"{self.prefix}/<body>/state",
                "frame_output": str(self._frame_pub.key_expr) if self._frame_pub is not None else None,
                "window": s.estimator.window,
                "window_samples": s.estimator.window_samples,
                "modes": s.estimator.modes,
                "bodies": s.input.bodies or "all",
                "max_bodies": s.history.max_bodies,
                "history_s": s.history.duration,
                "queue": {"size": s.queue.size, "policy": s.queue.policy},
            },
            "queue": {"depth": len(self._queue), "dropped": self.counters["dropped_queue"]},
            "processing_latency_ms": {**percentiles(lat), "first_arrival_s": float(arrival.min()) if len(arrival) else None},
            "counters": dict(self.counters),
            "bodies": bodies,
        }
