"""`posedot bench service`: end to end through zenoh on one machine.

Three processes: a load generator publishing poses (posedot_service.loadgen),
the service (`posedot serve`, causal mode), and this process subscribing to
the estimates. The raw baseline runs the same load generator straight into a
subscriber, with no service between. Latency is receive time minus the
pose's capture time, which the load generator stamps with the wall clock.
The load runs for a warm-up (bodies appear, publishers are declared) before
the measured seconds; latency figures count poses captured after it, and
the service's own figure (`@status?since=`) poses that arrived after it.
Throughput and losses count every pose.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import msgpack
import numpy as np
import zenoh

from .bench_knee import KNEES, knee, stages
from .zconfig import zenoh_config


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _conf(listen=None, connect=None) -> zenoh.Config:
    return zenoh_config(listen=[listen] if listen else [], connect=[connect] if connect else [])


class _Counter:
    """Counts poses received (a frame counts its bodies) and samples their latency."""

    def __init__(self, frames: bool, sample_every: int = 7):
        self.count = 0
        self.latencies: list[float] = []  # of poses captured at or after measure_from (wall time)
        self.measure_from = float("inf")  # set before the load starts
        self.first = self.last = None
        self._frames = frames
        self._every = sample_every
        self._lock = threading.Lock()

    def on_sample(self, sample) -> None:
        now = time.time()
        if self._frames:  # input or state frames: {"t", ["mode",] "bodies": {...}, ...}; read up to the body count
            unpacker = msgpack.Unpacker()
            unpacker.feed(sample.payload.to_bytes())
            fields = unpacker.read_map_header()
            t, bodies = None, 0
            for _ in range(fields):
                key = unpacker.unpack()
                if key == "bodies":
                    bodies = unpacker.read_map_header()
                    break
                value = unpacker.unpack()
                if key == "t":
                    t = value
        with self._lock:
            if self.first is None:
                self.first = now
            self.last = now
            if self._frames:
                self.count += bodies
                if t >= self.measure_from:
                    self.latencies.append(now - t)
                return
            self.count += 1
            k = self.count
        if k % self._every == 0:
            t = msgpack.unpackb(sample.payload.to_bytes())["t"]
            if t >= self.measure_from:
                with self._lock:
                    self.latencies.append(now - t)


def _healthy(session) -> bool:
    replies = [r.ok for r in session.get("posedot/@status", timeout=2.0) if r.ok]
    return bool(replies) and json.loads(replies[0].payload.to_string()).get("health") == "ok"


def _run(case: dict, through_service: bool, warmup: float, history_dir: str = "") -> dict:
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {
        **os.environ,
        "POSEDOT_INSTANCE": f"bench{port}",
        "POSEDOT_ESTIMATOR__MODES": '["causal"]',
        "POSEDOT_HISTORY__MAX_BODIES": "1000",
        "POSEDOT_QUEUE__SIZE": "2000000",
        "POSEDOT_LOG_LEVEL": "WARNING",
        "POSEDOT_HISTORY__DIR": history_dir,  # "": memory only
    }
    service = None
    counter = _Counter(frames=case["frames"])
    if through_service:
        service = subprocess.Popen([sys.executable, "-m", "posedot", "serve", "--listen", ep], env=env, stderr=subprocess.DEVNULL)
        session = zenoh.open(_conf(connect=ep))
        deadline = time.monotonic() + 300
        while not _healthy(session):  # kernels loaded and the history read back: a cold cache is not measured
            if time.monotonic() > deadline:
                raise RuntimeError("the service did not start")
            time.sleep(0.2)
        # frames in, frame state messages out: one message per frame each way, as in the raw baseline
        sub = session.declare_subscriber("posedot/frame" if case["frames"] else "posedot/*/state", counter.on_sample)
    else:
        session = zenoh.open(_conf(listen=ep))
        sub = session.declare_subscriber(case["frame_key"] if case["frames"] else "mocap/*/pose", counter.on_sample)
    start_at = time.time() + 2.0
    counter.measure_from = start_at + warmup
    gen = subprocess.run(
        [
            sys.executable, "-m", "posedot_service.loadgen", "--connect", ep,
            "--bodies", str(case["bodies"]), "--rate", str(case["rate"]), "--duration", str(warmup + case["duration"]),
            "--start-at", str(start_at), *(["--frames"] if case["frames"] else []),
        ],
        capture_output=True, text=True, timeout=600,
    )
    if gen.returncode != 0:
        raise RuntimeError(f"load generator failed: {gen.stderr[-2000:]}")
    report = json.loads(gen.stdout.strip().splitlines()[-1])
    expected = report["sent"]
    # wait until everything arrived or nothing more comes
    last, still = -1, time.monotonic()
    while counter.count < expected and time.monotonic() - still < 3.0:
        time.sleep(0.1)
        if counter.count != last:
            last, still = counter.count, time.monotonic()
    status = None
    if through_service:
        for r in session.get(f"posedot/@status?since={counter.measure_from!r}", timeout=10):
            if r.ok:
                status = json.loads(r.ok.payload.to_string())
    sub.undeclare()
    session.close()
    if service is not None:
        service.terminate()
        service.wait(timeout=60)
    lat = np.array(counter.latencies) * 1e3
    span = (counter.last - counter.first) if counter.first and counter.last and counter.last > counter.first else float("nan")
    return {
        "sent": expected,
        "received": counter.count,
        "lost": expected - counter.count,
        "offered_per_s": expected / report["seconds"],
        "received_per_s": counter.count / span if span == span else float("nan"),
        "generator_late_ticks": report["late"],
        "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
        "latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
        "queue_dropped": status["queue"]["dropped"] if status else None,
        "rejected": sum(sum(b["rejected"].values()) for b in status["bodies"].values()) if status else None,
        "processing_ms_p50": status["processing_latency_ms"].get("p50") if status else None,
        "processing_ms_p99": status["processing_latency_ms"].get("p99") if status else None,
        "processing_samples": status["processing_latency_ms"]["samples"] if status else None,
        "disk_dropped_rows": status["counters"].get("history_disk_dropped_rows", 0) if status else None,  # kept in memory only
        "worker_us_per_pose": status.get("worker_us_per_pose") if status else None,  # over the run, warm-up included
    }


def _ms(x) -> str:
    return "n/a" if x is None or x != x else f"{x:.2f} ms"


def _spread(runs: list) -> str:
    """The runs' in-service p99s, in order: the noise behind the median."""
    return "[" + ", ".join(_ms(r["processing_ms_p99"]).removesuffix(" ms") for r in runs) + "]"


def put_cost(repeat: int, n: int = 20_000) -> dict:
    """µs per put of a 400-byte state: a plain publisher against an AdvancedPublisher (cache of 1000, heartbeats),
    with no subscriber and with one in another session on loopback; interleaved, medians of repeat."""
    import zenoh.ext as ze

    port = _free_port()
    pub_s = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"], timestamping=True))
    sub_s = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    payload = bytes(400)
    pubs = {"plain": pub_s.declare_publisher("bench/plain"),
            "advanced": ze.declare_advanced_publisher(pub_s, "bench/advanced", cache=ze.CacheConfig(max_samples=1000),
                                                      sample_miss_detection=ze.MissDetectionConfig(heartbeat=0.5), publisher_detection=True)}
    out: dict = {}
    try:
        for subscribed in (False, True):
            subs = [sub_s.declare_subscriber(f"bench/{k}", lambda s: None) for k in pubs] if subscribed else []
            time.sleep(0.5)
            times = {k: [] for k in pubs}
            for _ in range(repeat):
                for k, pub in pubs.items():
                    t0 = time.perf_counter()
                    for _ in range(n):
                        pub.put(payload)
                    times[k].append((time.perf_counter() - t0) / n * 1e6)
            for sub in subs:
                sub.undeclare()
            out["subscribed" if subscribed else "alone"] = {k: statistics.median(v) for k, v in times.items()}
    finally:
        sub_s.close()
        pub_s.close()
    return out


CASES = {
    "per_pose_36k": {"bodies": 100, "rate": 360.0, "duration": 5.0, "frames": False},
    "per_pose_100k": {"bodies": 100, "rate": 1000.0, "duration": 5.0, "frames": False},
    "frames_300k": {"bodies": 100, "rate": 3000.0, "duration": 3.0, "frames": True},
    "latency_20k": {"bodies": 50, "rate": 400.0, "duration": 5.0, "frames": False},
}


def main(args) -> int:
    repeat = max(1, args.repeat)
    if args.duration is not None and not args.duration > 0:
        print(f"posedot bench service: --duration must be a positive number of seconds, not {args.duration}", file=sys.stderr)
        return 2
    if not args.warmup >= 0:
        print(f"posedot bench service: --warmup must be zero or more seconds, not {args.warmup}", file=sys.stderr)
        return 2
    unknown = sorted(set(args.case or ()) - set(CASES) - set(KNEES) - {"puts"})
    if unknown:
        print(f"posedot bench service: no case {', '.join(unknown)}; the cases are {', '.join([*CASES, 'puts', *KNEES])}", file=sys.stderr)
        return 2
    quick = args.quick
    results: dict = {}
    if not args.case or "puts" in args.case:
        cost = results["puts"] = put_cost(repeat, 2000 if quick else 20_000)
        for where, c in cost.items():
            print(f"puts, {'one subscriber' if where == 'subscribed' else 'no subscriber'}: plain {c['plain']:.2f} us, "
                  f"advanced (cache 1000) {c['advanced']:.2f} us a put", flush=True)
    for name in KNEES:
        if args.case and name in args.case:  # only when asked: each steps through many runs
            results[name] = knee(name, repeat, args.warmup, 1.0 if quick else (args.duration or 3.0), _run)
    for name, case in CASES.items():
        if args.case and name not in args.case:
            continue
        case = {**case, "frame_key": "mocap/frame"}
        if quick:
            case["duration"] = 1.0
        if args.duration is not None:
            case["duration"] = args.duration
        runs = {"raw": [], "service": [], "durable": []}
        for _ in range(repeat):  # interleaved: raw zenoh, the service with its history in memory, and on disk
            for mode in runs:
                with tempfile.TemporaryDirectory() as tmp:
                    runs[mode].append(_run(case, mode != "raw", args.warmup, tmp if mode == "durable" else ""))
        med = {mode: {k: statistics.median([r[k] for r in rs if r[k] is not None] or [float("nan")]) for k in rs[0] if k != "worker_us_per_pose"}
           for mode, rs in runs.items()}
        med["ratio_received_per_s"] = med["service"]["received_per_s"] / med["raw"]["received_per_s"]
        med["ratio_durable_received_per_s"] = med["durable"]["received_per_s"] / med["raw"]["received_per_s"]
        med["case"] = case
        med["runs"] = runs  # each run's figures, for the spread behind the medians
        results[name] = med
        r, s, d = med["raw"], med["service"], med["durable"]
        print(
            f"{name}: offered {s['offered_per_s']:.0f} poses/s ({case['bodies']} bodies at {case['rate']:g} Hz{', frames' if case['frames'] else ''}); "
            f"raw zenoh received {r['received_per_s']:.0f}/s, lost {r['lost']:.0f}, p50 {r['latency_ms_p50']:.2f} ms, p99 {r['latency_ms_p99']:.2f} ms; "
            f"through posedot {s['received_per_s']:.0f}/s, lost {s['lost']:.0f} (queue drops {s['queue_dropped']}, rejected {s['rejected']}), "
            f"p50 {s['latency_ms_p50']:.2f} ms, p99 {s['latency_ms_p99']:.2f} ms (in the service: p50 {_ms(s['processing_ms_p50'])}, "
            f"p99 {_ms(s['processing_ms_p99'])} {_spread(runs['service'])}, of {s['processing_samples']:.0f} samples); ratio {med['ratio_received_per_s']:.2f}; "
            f"with the history on disk {d['received_per_s']:.0f}/s, lost {d['lost']:.0f} (queue drops {d['queue_dropped']}), "
            f"p50 {d['latency_ms_p50']:.2f} ms, p99 {d['latency_ms_p99']:.2f} ms (in the service: p50 {_ms(d['processing_ms_p50'])}, "
            f"p99 {_ms(d['processing_ms_p99'])} {_spread(runs['durable'])}); ratio {med['ratio_durable_received_per_s']:.2f}; "
            f"rows kept in memory only, past the disk writer's backlog: {d['disk_dropped_rows']:.0f}; "
            f"the worker's us a pose (on disk): {stages(runs['durable'])}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0
