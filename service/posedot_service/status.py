"""The @status reply: settings in force, queue, processing latency, counters and every body's statistics."""

from __future__ import annotations

import time

import numpy as np


def percentiles(seconds: np.ndarray) -> dict:
    """p50/p99/max in ms of the last samples' processing latency (arrival to put)."""
    if len(seconds) == 0:
        return {"samples": 0}
    p50, p99 = np.percentile(seconds, [50, 99]) * 1e3
    return {"samples": int(len(seconds)), "p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(seconds.max() * 1e3), 3)}


def body_status(bodies, engines, last_t: dict, owner=lambda slot: None) -> dict:
    out, now = {}, time.time()
    for name, tr in bodies.tracks.items():
        latency = bodies.latency_ms[tr.slot]
        out[name] = {
            "owner": owner(tr.slot),  # the group's instance that publishes it and answers for it
            "received": int(bodies.received[tr.slot]),
            "input_gaps": int(bodies.input_gaps[tr.slot]),  # poses missing by the numbers ("seq") its bridge sent
            "input_restarts": int(bodies.input_restarts[tr.slot]),  # times those numbers went back
            "rejected": dict(tr.rejected),
            "estimated": int(bodies.estimated[tr.slot]),
            "published": int(bodies.published[tr.slot]),
            "last_t": last_t.get(tr.slot),
            "rate_hz": round(float(bodies.rate_hz[tr.slot]), 3),
            "latency_ms": None if np.isnan(latency) else round(float(latency), 3),
            "age_s": round(now - float(bodies.last_seen[tr.slot]), 3),  # since its last sample arrived (wall clock)
            "pending": engines.pending(tr.slot, tr.ns),
        }
    return out


def history_status(service) -> dict:
    """Where the history is kept, what it takes on disk, and what was found wrong with the file at start."""
    disk, writer = service.disk_file, service.disk
    out = {"durable": writer is not None, "file": str(disk.path) if disk is not None else None,
           "problem": disk.problem if disk is not None else None}
    if writer is not None:
        out.update(writer.stats)
    return out


def worker_stages(stages: dict) -> dict:
    """The worker's time per pose and stage since start, in µs (a stage's wall time over the poses decoded)."""
    poses = stages["poses"]
    out = {k: (1e6 * v / poses if poses else None) for k, v in stages.items() if k != "poses"}
    return {**out, "poses": int(poses)}


def status_reply(service, since: float | None = None, lock_timeout: float | None = None) -> dict:
    """The processing latency of the last 100k samples, or of those that arrived since then (Unix s).

    With lock_timeout, a worker that holds the lock longer leaves the bodies out ("busy": true)
    rather than delaying the reply.
    """
    s = service.settings
    timeout = -1 if lock_timeout is None else lock_timeout
    bodies, lat, arrival, group_status = {}, [], [], None
    last_t = service.store.last_keys(timeout)  # newest folded pose of each body
    busy = last_t is None
    if not busy and service.lock.acquire(timeout=timeout):
        try:
            group = service.group
            bodies = body_status(service.bodies, service.engines, last_t, group.owner if group.enabled else lambda slot: s.instance)
            group_status = group.status()
            lat, arrival = list(service.latency), list(service.arrival)  # copies: the worker waits for this lock
        finally:
            service.lock.release()
    else:
        busy = True
    lat, arrival = np.array(lat), np.array(arrival)
    if since is not None:
        lat, arrival = lat[arrival >= since], arrival[arrival >= since]
    frame_pub = service.outputs.frame_pub
    return {
        "instance": s.instance,
        "health": service.health,
        "busy": busy,
        "uptime_s": round(time.time() - service.started, 3),
        "config": {
            "input": s.input.key,
            "quat_order": s.input.quat_order,
            "position_unit": s.input.position_unit,
            "time_unit": s.input.time_unit,
            "frame_key": s.input.frame_key,
            "output": f"{s.output.prefix}/<body>/state",
            "frame_output": str(frame_pub.key_expr) if frame_pub is not None else None,
            "method": s.estimator.method,
            "lag": s.estimator.lag,
            "max_lag": s.estimator.max_lag,
            "smoothing": s.estimator.smoothing,
            "window": s.estimator.window,
            "window_samples": s.estimator.window_samples,
            "modes": s.estimator.modes,
            "bodies": s.input.bodies or "all",
            "max_bodies": s.history.max_bodies,
            "history_s": s.history.duration,
            "queue": {"size": s.queue.size, "policy": s.queue.policy},
        },
        "queue": {"depth": len(service.input), "dropped": service.counters["dropped_queue"]},
        "history": history_status(service),
        "group": group_status,
        "processing_latency_ms": {**percentiles(lat), "first_arrival_s": float(arrival.min()) if len(arrival) else None},
        "worker_us_per_pose": worker_stages(service.stages),
        "counters": dict(service.counters),
        "bodies": bodies,
    }
