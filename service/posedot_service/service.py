"""The zenoh service: ingest poses, estimate per body, publish, answer queries.

Threads: zenoh's callbacks only enqueue (input samples, queries); one worker
estimates and publishes; one answers queries. Body state is shared under a lock.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections import defaultdict, deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

import posedot
import posedot.quaternion
from posedot import ros2, wire
from posedot.errors import InvalidPose
from posedot.multistream import MultiStreamingEstimator, rejection
from posedot.regression import N_OUT, OUT_VALID, OUTPUTS

from .config import Settings
from .history import History
from .timerange import TimeRange, parse_range, parse_time

log = logging.getLogger("posedot.service")
_MSGPACK = zenoh.Encoding(wire.MSGPACK)
_JSON = zenoh.Encoding.APPLICATION_JSON
_EST_WIDTH = N_OUT + 1 + 7  # solved row, n, p, q
_POSE_WIDTH = 8  # p, q, present
_FOLD_EVERY = 0.05  # seconds between history folds (on their own thread)
_CYCLE_BYTES = 256 * 1024  # payload bytes per worker cycle: ~4000 poses, or ~40 frames of 100 bodies
_NO_P = [0.0, 0.0, 0.0]  # placeholders of a dropout's pose
_NO_Q = [1.0, 0.0, 0.0, 0.0]


class _RateLimitedLog:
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


@dataclass(frozen=True)
class _Malformed:
    reason: str


@dataclass
class _Track:
    """Everything the service holds for one body."""

    name: str
    slot: int  # its row in the engines' state
    imu: posedot.VirtualImu | None
    publisher: object
    tail: bytes  # the msgpack "body" entry that ends each of its state messages
    ns: bool | None = None  # time type, fixed by its first pose
    poses: History | None = None
    estimates: dict = field(default_factory=dict)  # mode -> History
    received: int = 0
    published: int = 0
    rejected: dict = field(default_factory=lambda: defaultdict(int))
    last_t: object = None
    rate_t0: float = field(default_factory=time.monotonic)
    rate_count: int = 0
    rate_hz: float = 0.0
    ros: dict = field(default_factory=dict)  # ROS 2 message type -> [publisher, token, gid, sequence]
    latency_ms: float = float("nan")  # callback to put, of its last sample in the last cycle
    queued_at: float = 0.0


class Service:
    """posedot on a zenoh session. start() declares everything; stop() drains and undeclares."""

    def __init__(self, settings: Settings, session: zenoh.Session, stamped_by_zenoh: bool = False):
        self.settings = settings
        self.session = session
        self._stamp = not stamped_by_zenoh  # otherwise each put gets a timestamp here
        s = settings
        self.prefix = s.output.prefix
        self._queue: queue.Queue = queue.Queue(maxsize=s.queue.size)
        self._queries: queue.Queue = queue.Queue(maxsize=1024)
        self._lock = threading.Lock()  # body state and engines (the worker)
        self._hist_lock = threading.Lock()  # the bodies' histories (the folder, queries); taken after _lock
        self._tracks: dict[str, _Track] = {}
        self._by_slot: list[_Track] = []
        self._engines: dict = {}  # (mode, ns) -> MultiStreamingEstimator over every body's slot
        self._pose_chunks: list = []  # accepted poses not yet folded into the bodies' histories
        self._est_chunks: dict = {}  # mode -> estimates not yet folded
        self._log = _RateLimitedLog()
        self._subscribers: list = []
        self._declared: list = []
        self._threads: list[threading.Thread] = []
        self._running = threading.Event()
        self._started = time.time()
        self.counters = defaultdict(int)  # dropped_queue, rejected_body_samples, malformed, ...
        self._latency: deque = deque(maxlen=100_000)  # seconds from zenoh callback to estimates put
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
        _warm_up()
        self._running.set()
        self._threads = [
            threading.Thread(target=self._work, name="posedot-estimate", daemon=True),
            threading.Thread(target=self._answer, name="posedot-query", daemon=True),
            threading.Thread(target=self._folder, name="posedot-history", daemon=True),
        ]
        for th in self._threads:
            th.start()
        self._subscribers.append(z.declare_subscriber(self._input_expr, self._on_pose))
        if s.input.frame_key:
            self._subscribers.append(z.declare_subscriber(s.input.frame_key, self._on_frame))
        if s.ros2.enabled:
            self._subscribers.append(z.declare_subscriber(self._ros_expr, self._on_ros_pose))
        for what in ("state", "estimate", "pose"):
            self._declared.append(z.declare_queryable(f"{self.prefix}/*/{what}", self._on_query))
        self._declared.append(z.declare_queryable(f"{self.prefix}/@status", self._on_query))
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
        for track in self._tracks.values():
            track.publisher.undeclare()
            for pub, token, _, _ in track.ros.values():
                token.undeclare()
                pub.undeclare()
        self._declared.clear()

    # -- zenoh callbacks: enqueue only -------------------------------------------
    def _enqueue(self, item) -> None:
        q = self._queue
        try:
            if self.settings.queue.policy == "block":
                q.put(item, timeout=self.settings.queue.block_timeout)
            else:
                q.put_nowait(item)
        except queue.Full:
            self.counters["dropped_queue"] += 1

    def _on_pose(self, sample: zenoh.Sample) -> None:
        self._enqueue((0, str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.monotonic()))

    def _on_frame(self, sample: zenoh.Sample) -> None:
        self._enqueue((1, str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.monotonic()))

    def _on_ros_pose(self, sample: zenoh.Sample) -> None:
        self._enqueue((2, str(sample.key_expr), sample.payload.to_bytes(), "application/cdr", time.monotonic()))

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            query.reply_err("posedot: too many queries in progress, try again")

    # -- estimation worker ----------------------------------------------------------
    def _work(self) -> None:
        q = self._queue
        while self._running.is_set() or not q.empty():
            try:
                items = [q.get(timeout=0.05)]
            except queue.Empty:
                continue
            size = len(items[0][2])
            while size < _CYCLE_BYTES:  # bounded cycles: a backlog is worked off in steps
                try:
                    items.append(q.get_nowait())
                except queue.Empty:
                    break
                size += len(items[-1][2])
            with self._lock:
                self._cycle(items)
            done = time.monotonic()
            self._latency.extend(done - item[4] for item in items)

    def _track(self, body: str) -> _Track | None:
        track = self._tracks.get(body)
        if track is not None:
            return track
        if self._allow and body not in self._allow:
            self.counters["ignored_body_samples"] += 1
            return None
        s = self.settings
        if len(self._tracks) >= s.history.max_bodies:
            # counted per sample, logged per reason only: random keys must not grow any state
            self.counters["rejected_body_samples"] += 1
            self._log.warning("bodies", "max_bodies", f"new body {body!r} rejected: max_bodies={s.history.max_bodies} reached")
            return None
        imu_cfg = s.imu.get(body, s.imu.get("*"))
        imu = posedot.VirtualImu(imu_cfg.lever_arm, imu_cfg.orientation, imu_cfg.gravity) if imu_cfg else None
        cc = zenoh.CongestionControl.BLOCK if s.output.congestion_control == "block" else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(f"{self.prefix}/{body}/state", encoding=_MSGPACK, congestion_control=cc)
        track = _Track(body, len(self._tracks), imu, pub, wire.body_entry(body))
        if s.ros2.publish:
            self._declare_ros(track)
        self._tracks[body] = track
        self._by_slot.append(track)
        log.info("new body %s", body)
        return track

    def _cycle(self, items: list) -> None:
        """Decode a batch of input samples and estimate all of them, whatever their bodies."""
        cols = {False: ([], [], [], [], []), True: ([], [], [], [], [])}  # slot, t, p, q, valid per time type
        xyzw = self.settings.input.quat_order == "xyzw"
        for kind, key, payload, encoding, queued_at in items:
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
                    track.received += 1
                    track.rejected[exc.reason] += 1
                continue
            for name, t, p, qv, valid in entries:
                track = self._track(name)
                if track is None:
                    continue
                track.received += 1
                track.queued_at = queued_at
                ns = isinstance(t, int)
                if track.ns is None:
                    track.ns = ns
                elif track.ns != ns:
                    track.rejected["time_type"] += 1
                    unit = "integer nanoseconds (t_ns)" if track.ns else "float seconds (t)"
                    self._log.warning(name, "time_type", f"timestamp {t!r} is not in {unit}, like the body's first pose")
                    continue
                c = cols[ns]
                c[0].append(track.slot)
                c[1].append(t)
                c[2].append(p if valid else _NO_P)
                c[3].append(qv if valid else _NO_Q)
                c[4].append(valid)
        for ns, c in cols.items():
            if c[0]:
                self._estimate(ns, c)
        now = time.monotonic()
        for track in self._tracks.values():
            if track.queued_at:
                track.latency_ms = (now - track.queued_at) * 1e3
                track.queued_at = 0.0
            if now - track.rate_t0 >= 1.0:
                track.rate_hz = (track.received - track.rate_count) / (now - track.rate_t0)
                track.rate_t0, track.rate_count = now, track.received

    def _engine(self, mode: str, ns: bool) -> MultiStreamingEstimator:
        engine = self._engines.get((mode, ns))
        if engine is None:
            e = self.settings.estimator
            engine = self._engines[(mode, ns)] = MultiStreamingEstimator(
                self.settings.history.max_bodies, window=e.window, mode=mode, ns=ns,
                quat_order="wxyz", max_gap=e.max_gap, min_samples=e.min_samples,
            )
        return engine

    def _estimate(self, ns: bool, cols) -> None:
        slots = np.array(cols[0], dtype=np.int64)
        t = np.array(cols[1], dtype=np.int64 if ns else np.float64)
        P = np.array(cols[2], dtype=np.float64).reshape(-1, 3)
        Q = np.array(cols[3], dtype=np.float64).reshape(-1, 4)
        valid = np.array(cols[4], dtype=bool)
        for k, mode in enumerate(self.settings.estimator.modes):
            out_slots, est, codes = self._engine(mode, ns).push(slots, t, P, Q, valid)
            if k == 0:  # every mode sees the same samples: count and keep them once
                self._account(slots, t, P, Q, valid, codes)
            self._publish(mode, out_slots, est)

    def _account(self, slots, t, P, Q, valid, codes) -> None:
        """Rejections per body and reason; the accepted poses (and dropouts) into the raw history."""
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
        m = len(est)
        if m == 0:
            return
        by_slot = self._by_slot
        tracks = [by_slot[b] for b in slots.tolist()]
        with_imu = np.array([tr.imu is not None for tr in tracks])
        payloads: list = [None] * m
        plain = np.flatnonzero(~with_imu)
        if len(plain):
            sub = est.take(plain)
            for i, payload in zip(plain.tolist(), wire.pack_states_many(sub, [tracks[i].tail for i in plain.tolist()])):
                payloads[i] = payload
        for slot in np.unique(slots[with_imu]).tolist():
            idx = np.flatnonzero(slots == slot)
            sub = est.take(idx)
            track = by_slot[slot]
            for i, payload in zip(idx.tolist(), wire.pack_states_many(sub, [track.tail] * len(idx), track.imu.measure(sub))):
                payloads[i] = payload
        if self._stamp:
            stamp = self.session.new_timestamp
            for track, payload in zip(tracks, payloads):
                track.publisher.put(payload, timestamp=stamp())
                track.published += 1
        else:
            for track, payload in zip(tracks, payloads):
                track.publisher.put(payload)
                track.published += 1
        table = np.empty((m, _EST_WIDTH))  # built here, a little per cycle, so folds stay short
        for j, name in enumerate(OUTPUTS):
            table[:, 3 * j : 3 * j + 3] = getattr(est, name)
        table[:, OUT_VALID] = est.valid
        table[:, N_OUT] = est.n
        table[:, N_OUT + 1 : N_OUT + 4] = est.p
        table[:, N_OUT + 4 :] = est.q
        self._est_chunks.setdefault(mode, []).append((slots, est.t, table))
        if self.settings.ros2.publish and mode == self.settings.estimator.modes[0]:
            self._publish_ros(tracks, est)

    def _declare_ros(self, track: _Track) -> None:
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
            self._fold_pending()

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
        """Move poses and estimates of past cycles into each body's bounded history (under _hist_lock)."""
        s = self.settings.history
        by_slot = self._by_slot
        if pose_chunks:
            for slot, keys, rows in _split_by_slot(pose_chunks):
                track = by_slot[slot]
                if track.poses is None:
                    track.poses = History(_POSE_WIDTH, s.duration, s.max_samples, ns=track.ns)
                track.poses.append(keys, rows)
                track.last_t = keys[-1].item()
        for mode, chunks in est_chunks.items():
            if not chunks:
                continue
            for slot, keys, rows in _split_by_slot(chunks):
                track = by_slot[slot]
                hist = track.estimates.get(mode)
                if hist is None:
                    hist = track.estimates[mode] = History(_EST_WIDTH, s.duration, s.max_samples, ns=track.ns)
                hist.append(keys, rows)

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
            query.reply(key, json.dumps(self.status()), encoding=_JSON)
            return
        what = key.rsplit("/", 1)[-1]
        params = query.parameters
        try:
            opts = _QueryOptions.parse(params, self.settings)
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

    def _snapshot(self, track: _Track, what: str, opts: "_QueryOptions"):
        """Copy what a query needs out of the shared state (under the lock)."""
        if what == "state":
            mode = opts.mode or self.settings.estimator.modes[0]
            hist = track.estimates.get(mode)
            if hist is None or len(hist) == 0:
                return None
            if opts.time is None:
                sl = slice(len(hist) - 1, len(hist))
            else:
                sl = hist.select(opts.time)
            return ("state", hist.keys()[sl].copy(), hist.rows()[sl].copy(), mode)
        if track.poses is None or len(track.poses) == 0:
            return None
        if what == "pose":
            sl = slice(None) if opts.time is None else track.poses.select(opts.time)
            return ("pose", track.poses.keys()[sl].copy(), track.poses.rows()[sl].copy(), None)
        # estimate: raw poses around the range, re-estimated outside the lock
        margin = opts.window
        if opts.instant is not None:
            rng = TimeRange(opts.instant - margin, opts.instant + margin)
        elif opts.time is not None:
            rng = TimeRange(opts.time.start - margin, opts.time.end + margin)
        else:
            rng = TimeRange()
        sl = track.poses.select(rng)
        return ("estimate", track.poses.keys()[sl].copy(), track.poses.rows()[sl].copy(), track.imu)

    def _render(self, body: str, what: str, data, opts: "_QueryOptions") -> list:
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
            est = _rows_to_estimates(keys, rows, self.settings.estimator.window, extra)
            track = self._tracks[body]
            reading = track.imu.measure(est) if track.imu is not None else None
            return [(f"{self.prefix}/{body}/state", payload) for payload in wire.pack_states_many(est, [track.tail] * len(est), reading)]
        # re-estimate
        present = rows[:, 7] > 0
        if present.sum() == 0:
            return []
        q = np.where(present[:, None], rows[:, 3:7], [1.0, 0, 0, 0])
        est = posedot.estimate(keys, np.nan_to_num(rows[:, :3]), q, window=opts.window, mode=opts.est_mode, valid=present)
        secs = _key_to_s(keys)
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
    def status(self) -> dict:
        s = self.settings
        with self._lock:
            bodies = {
                name: {
                    "received": tr.received,
                    "rejected": dict(tr.rejected),
                    "published": tr.published,
                    "last_t": tr.last_t,
                    "rate_hz": round(tr.rate_hz, 3),
                    "latency_ms": None if tr.latency_ms != tr.latency_ms else round(tr.latency_ms, 3),
                    "pending": {m: e.pending(tr.slot) for (m, ns), e in self._engines.items() if ns == tr.ns},
                }
                for name, tr in self._tracks.items()
            }
            lat = np.array(self._latency)
        return {
            "instance": s.instance,
            "uptime_s": round(time.time() - self._started, 3),
            "config": {
                "input": s.input.key,
                "frame_key": s.input.frame_key,
                "output": f"{self.prefix}/<body>/state",
                "window": s.estimator.window,
                "modes": s.estimator.modes,
                "bodies": s.input.bodies or "all",
                "max_bodies": s.history.max_bodies,
                "history_s": s.history.duration,
                "queue": {"size": s.queue.size, "policy": s.queue.policy},
            },
            "queue": {"depth": self._queue.qsize(), "dropped": self.counters["dropped_queue"]},
            "processing_latency_ms": _percentiles(lat),
            "counters": dict(self.counters),
            "bodies": bodies,
        }


def _split_by_slot(chunks):
    """Chunks of (slots, keys, rows) in arrival order -> (slot, keys, rows) per slot, order kept."""
    slots = np.concatenate([c[0] for c in chunks])
    keys = np.concatenate([c[1] for c in chunks])
    rows = np.concatenate([c[2] for c in chunks])
    order = np.argsort(slots, kind="stable")
    slots, keys, rows = slots[order], keys[order], rows[order]
    cuts = np.flatnonzero(np.diff(slots)) + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(slots)]):
        yield int(slots[a]), keys[a:b], rows[a:b]


def _percentiles(seconds: np.ndarray) -> dict:
    """p50/p99/max in ms of the last samples' processing latency (callback to publish)."""
    if len(seconds) == 0:
        return {"samples": 0}
    p50, p99 = np.percentile(seconds, [50, 99]) * 1e3
    return {"samples": int(len(seconds)), "p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(seconds.max() * 1e3), 3)}


def _warm_up() -> None:
    """Load the compiled kernels now, so that the first poses do not wait for them."""
    t = np.arange(40) / 100.0
    p, q = np.zeros((40, 3)), np.tile([1.0, 0, 0, 0], (40, 1))
    for mode in ("centered", "causal"):
        for keys in (t, (t * 1e9).astype(np.int64)):
            engine = MultiStreamingEstimator(2, window=0.1, mode=mode, ns=keys.dtype.kind == "i", capacity=8)
            _, est, _ = engine.push(np.zeros(40, np.int64), keys, p, q)
            engine.flush()
            wire.pack_states_many(est, [wire.body_entry("warm-up")] * len(est))
            posedot.estimate(keys, p, q, mode=mode)


def _key_to_s(keys):
    a = np.asarray(keys)
    return a.astype(np.float64) * 1e-9 if np.issubdtype(a.dtype, np.integer) else a.astype(np.float64)


def _rows_to_estimates(keys, rows, window, mode) -> posedot.Estimates:
    return posedot.Estimates.from_rows(
        keys, rows[:, N_OUT + 1 : N_OUT + 4], rows[:, N_OUT + 4 :], rows[:, :N_OUT], rows[:, N_OUT].astype(np.int64), window, mode
    )


@dataclass
class _QueryOptions:
    time: TimeRange | None
    limit: int
    cap: int
    mode: str | None  # state: which estimator's history
    window: float  # estimate: window to re-estimate with
    est_mode: str
    instant: float | None

    @classmethod
    def parse(cls, params, settings: Settings) -> "_QueryOptions":
        cap = settings.history.query_cap
        get = params.get
        time_range = parse_range(get("_time")) if get("_time") else None
        limit = cap
        if get("limit"):
            try:
                limit = int(get("limit"))
            except ValueError:
                raise ValueError(f"limit={get('limit')!r} is not a whole number") from None
            if limit < 1:
                raise ValueError("limit must be at least 1")
            if limit > cap:
                raise ValueError(f"limit={limit} is over the server's cap of {cap}")
        mode = get("mode")
        if mode is not None and mode not in ("centered", "causal"):
            raise ValueError(f"mode={mode!r}: expected centered or causal")
        window = settings.estimator.window
        if get("window"):
            try:
                window = float(get("window"))
            except ValueError:
                window = -1.0
            if not (window > 0 and math.isfinite(window)):
                raise ValueError(f"window={get('window')!r} is not a positive number of seconds")
        instant = parse_time(get("t")) if get("t") else None
        # with limit, the first N in time order are returned, so the cap cannot be exceeded
        return cls(time_range, limit, cap if not get("limit") else math.inf, mode, window, mode or settings.estimator.modes[0], instant)
