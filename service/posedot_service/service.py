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
from posedot import wire
from posedot.errors import InvalidPose
from posedot.regression import N_OUT, OUT_VALID, OUTPUTS

from .config import Settings
from .history import History
from .timerange import TimeRange, parse_range, parse_time

log = logging.getLogger("posedot.service")
_MSGPACK = zenoh.Encoding(wire.MSGPACK)
_JSON = zenoh.Encoding.APPLICATION_JSON
_EST_WIDTH = N_OUT + 1 + 7  # solved row, n, p, q
_POSE_WIDTH = 8  # p, q, present


class _RateLimitedLog:
    """At most one line per (key, reason) per interval; counts what it held back."""

    def __init__(self, interval: float = 5.0):
        self.interval = interval
        self._last: dict = {}
        self._held: dict = defaultdict(int)

    def warning(self, key: str, reason: str, message: str) -> None:
        now = time.monotonic()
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
    estimators: dict
    imu: posedot.VirtualImu | None
    publisher: object
    poses: History | None = None
    estimates: dict = field(default_factory=dict)  # mode -> History
    ns: bool | None = None
    received: int = 0
    published: int = 0
    rejected: dict = field(default_factory=lambda: defaultdict(int))
    last_t: object = None
    rate_t0: float = field(default_factory=time.monotonic)
    rate_count: int = 0
    rate_hz: float = 0.0
    latest: dict = field(default_factory=dict)  # mode -> (key, seconds, row)


class Service:
    """posedot on a zenoh session. start() declares everything; stop() drains and undeclares."""

    def __init__(self, settings: Settings, session: zenoh.Session):
        self.settings = settings
        self.session = session
        s = settings
        self.prefix = s.output.prefix
        self._queue: queue.Queue = queue.Queue(maxsize=s.queue.size)
        self._queries: queue.Queue = queue.Queue(maxsize=1024)
        self._lock = threading.Lock()
        self._tracks: dict[str, _Track] = {}
        self._log = _RateLimitedLog()
        self._subscribers: list = []
        self._declared: list = []
        self._threads: list[threading.Thread] = []
        self._running = threading.Event()
        self._started = time.time()
        self.counters = defaultdict(int)  # dropped_queue, rejected_bodies, malformed, ...
        self._latency: deque = deque(maxlen=100_000)  # seconds from zenoh callback to estimates put
        template = s.input.key
        self._body_chunk = template.split("/").index("{body}")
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
        ]
        for th in self._threads:
            th.start()
        self._subscribers.append(z.declare_subscriber(self._input_expr, self._on_pose))
        if s.input.frame_key:
            self._subscribers.append(z.declare_subscriber(s.input.frame_key, self._on_frame))
        for what in ("state", "estimate", "pose"):
            self._declared.append(z.declare_queryable(f"{self.prefix}/*/{what}", self._on_query))
        self._declared.append(z.declare_queryable(f"{self.prefix}/@status", self._on_query))
        self._declared.append(z.liveliness().declare_token(f"{self.prefix}/@alive/{s.instance}"))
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
            for track in self._tracks.values():
                for mode, est in track.estimators.items():
                    self._publish(track, mode, est.flush())
        for d in self._declared:
            d.undeclare()
        for track in self._tracks.values():
            track.publisher.undeclare()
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
            while len(items) < 4096:
                try:
                    items.append(q.get_nowait())
                except queue.Empty:
                    break
            per_body: dict[str, list] = defaultdict(list)
            arrived: dict[str, list] = defaultdict(list)
            for kind, key, payload, encoding, queued_at in items:
                body = key.split("/")[self._body_chunk] if kind == 0 else None
                try:
                    obj = wire.loads(payload, encoding)
                    if kind == 0:
                        poses = wire.decode_poses(obj)
                        per_body[body].extend(poses)
                        arrived[body].extend([queued_at] * len(poses))
                    else:
                        t, entries = wire.decode_frame(obj)
                        for name, p, qv, valid in entries:
                            per_body[name].append((t, p, qv, valid))
                            arrived[name].append(queued_at)
                except InvalidPose as exc:
                    self.counters["malformed"] += 1
                    self._log.warning(key, exc.reason, str(exc))
                    if body is not None:  # counted on the body, in order
                        per_body[body].append(_Malformed(exc.reason))
            with self._lock:
                for body, samples in per_body.items():
                    self._process(body, samples)
                    done = time.monotonic()
                    self._latency.extend(done - a for a in arrived[body])

    def _track(self, body: str) -> _Track | None:
        track = self._tracks.get(body)
        if track is not None:
            return track
        if self._allow and body not in self._allow:
            self.counters["ignored_bodies"] += 1
            return None
        if len(self._tracks) >= self.settings.history.max_bodies:
            self.counters["rejected_bodies"] += 1
            self._log.warning(body, "max_bodies", f"new body {body!r} rejected: max_bodies={self.settings.history.max_bodies} reached")
            return None
        s = self.settings
        est = {
            m: posedot.StreamingEstimator(
                window=s.estimator.window,
                mode=m,
                quat_order=s.input.quat_order,
                max_gap=s.estimator.max_gap,
                min_samples=s.estimator.min_samples,
            )
            for m in s.estimator.modes
        }
        imu_cfg = s.imu.get(body, s.imu.get("*"))
        imu = posedot.VirtualImu(imu_cfg.lever_arm, imu_cfg.orientation, imu_cfg.gravity) if imu_cfg else None
        cc = zenoh.CongestionControl.BLOCK if s.output.congestion_control == "block" else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(f"{self.prefix}/{body}/state", encoding=_MSGPACK, congestion_control=cc)
        track = _Track(body, est, imu, pub)
        self._tracks[body] = track
        log.info("new body %s", body)
        return track

    def _process(self, body: str, samples: list) -> None:
        track = self._track(body)
        if track is None:
            return
        track.received += len(samples)
        run: list = []
        for sample in samples + [None]:
            if isinstance(sample, _Malformed):
                track.rejected[sample.reason] += 1
                continue
            if sample is not None and sample[3]:
                run.append(sample)
                continue
            if run:
                self._push_run(track, run)
                run = []
            if sample is not None:  # tracking lost: a gap
                for mode, est in track.estimators.items():
                    self._publish(track, mode, est.gap())
                t = sample[0]
                same_type = isinstance(t, int) == bool(track.ns)
                if track.poses is not None and same_type and t > track.last_t:
                    # kept as a dropout row, so that re-estimation splits here too
                    track.poses.append(np.array([t]), np.full((1, _POSE_WIDTH), np.nan))
                    track.last_t = t
        now = time.monotonic()
        if now - track.rate_t0 >= 1.0:
            track.rate_hz = (track.received - track.rate_count) / (now - track.rate_t0)
            track.rate_t0, track.rate_count = now, track.received

    def _push_run(self, track: _Track, run: list) -> None:
        ts = [s[0] for s in run]
        ps = [s[1] for s in run]
        qs = [s[2] for s in run]
        accepted: list[int] = []
        for k, (mode, est) in enumerate(track.estimators.items()):
            up = est.push_many(ts, ps, qs)
            if k == 0:  # every estimator sees the same samples: count once
                for r in up.rejected:
                    track.rejected[r.reason] += 1
                    self._log.warning(self.settings.input.key.replace("{body}", track.name), r.reason, str(r))
                accepted = np.flatnonzero(up.accepted).tolist()
                if track.ns is None and accepted:
                    track.ns = isinstance(ts[accepted[0]], int)
            self._publish(track, mode, up.estimates)
        if not accepted:
            return
        if track.poses is None:
            s = self.settings.history
            track.poses = History(_POSE_WIDTH, s.duration, s.max_samples, ns=track.ns)
        rows = np.empty((len(accepted), _POSE_WIDTH))
        rows[:, :3] = [ps[i] for i in accepted]
        qa = np.asarray([qs[i] for i in accepted], dtype=float)
        if self.settings.input.quat_order == "xyzw":
            qa = qa[:, [3, 0, 1, 2]]
        rows[:, 3:7] = qa / np.linalg.norm(qa, axis=1, keepdims=True)
        rows[:, 7] = 1.0
        track.poses.append(np.array([ts[i] for i in accepted]), rows)
        track.last_t = ts[accepted[-1]]

    def _publish(self, track: _Track, mode: str, est: posedot.Estimates) -> None:
        m = len(est)
        if m == 0:
            return
        imu = track.imu.measure(est) if track.imu is not None else None
        put, stamp = track.publisher.put, self.session.new_timestamp
        for payload in wire.pack_states(track.name, est, imu):
            put(payload, timestamp=stamp())
        track.published += m
        hist = track.estimates.get(mode)
        if hist is None:
            s = self.settings.history
            hist = track.estimates[mode] = History(_EST_WIDTH, s.duration, s.max_samples, ns=track.ns)
        rows = np.empty((m, _EST_WIDTH))
        for j, name in enumerate(OUTPUTS):
            rows[:, 3 * j : 3 * j + 3] = getattr(est, name)
        rows[:, OUT_VALID] = est.valid
        rows[:, N_OUT] = est.n
        rows[:, N_OUT + 1 : N_OUT + 4] = est.p
        rows[:, N_OUT + 4 :] = est.q
        hist.append(est.t, rows)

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
            bodies = [b for b in self._tracks if query.key_expr.intersects(zenoh.KeyExpr(f"{self.prefix}/{b}/{what}"))]
            work = [self._snapshot(self._tracks[b], what, opts) for b in bodies]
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
            mode = opts.mode or next(iter(track.estimators))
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
            imu = self._tracks[body].imu
            reading = imu.measure(est) if imu is not None else None
            return [(f"{self.prefix}/{body}/state", payload) for payload in wire.pack_states(body, est, reading)]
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
        return [(out_key, payload) for payload in wire.pack_states(body, sub, reading)]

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
                    "pending": {m: e.pending for m, e in tr.estimators.items()},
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
        est = posedot.StreamingEstimator(window=0.1, mode=mode)
        est.push_many(t.tolist(), p, q)
        est.push_many((t + 1.0).tolist(), p, q)
        est.flush()
        posedot.estimate(t, p, q, mode=mode)
        posedot.estimate((t * 1e9).astype(np.int64), p, q, mode=mode)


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
