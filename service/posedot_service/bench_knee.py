"""The knee of a service case: the highest offered rate carried with zero loss, found by stepping the rate.

Each step runs raw zenoh (the load generator straight into a subscriber) and the service (its
history on disk, the default) interleaved, `repeat` times each, with the same load generator as
`posedot bench service`'s other cases. A rate holds for a side when the median of its runs lost
nothing, received at least 95 % of the rate, and delivered with a median latency under 100 ms
(a run that falls ever further behind fails the last). A side stops stepping after two rates in
a row that do not hold; its knee is the highest rate that held.
"""

from __future__ import annotations

import statistics
import tempfile

KNEES = {
    "knee_per_pose": {"bodies": 100, "frames": False, "rates": (50e3, 75e3, 100e3, 150e3, 200e3, 250e3, 300e3, 400e3)},
    "knee_frames": {"bodies": 100, "frames": True, "rates": (200e3, 300e3, 450e3, 600e3, 800e3, 1e6, 1.25e6)},
}
_KEYS = ("offered_per_s", "received_per_s", "lost", "latency_ms_p50", "latency_ms_p99", "processing_ms_p50", "processing_ms_p99")


def holds(run: dict, rate: float) -> bool:
    """A run (or the median of runs) carried `rate` poses/s: nothing lost, kept up, not ever further behind."""
    return run["lost"] == 0 and run["received_per_s"] >= 0.95 * rate and run["latency_ms_p50"] < 100.0


def knee(name: str, repeat: int, warmup: float, duration: float, run_case) -> dict:
    """Steps the rate of knee case `name`; run_case(case, through_service, warmup, history_dir) -> run figures."""
    spec = KNEES[name]
    steps, failed, best = [], {"raw": 0, "service": 0}, {"raw": None, "service": None}
    for rate in spec["rates"]:
        sides = [side for side in ("raw", "service") if failed[side] < 2]
        if not sides:
            break
        case = {"bodies": spec["bodies"], "rate": rate / spec["bodies"], "duration": duration, "frames": spec["frames"],
                "frame_key": "mocap/frame"}
        runs: dict = {side: [] for side in sides}
        for _ in range(repeat):  # interleaved
            for side in sides:
                with tempfile.TemporaryDirectory() as tmp:
                    runs[side].append(run_case(case, side == "service", warmup, tmp if side == "service" else ""))
        step = {"rate": rate}
        for side, rs in runs.items():
            med = {k: statistics.median([r[k] for r in rs if r.get(k) is not None] or [float("nan")]) for k in _KEYS}
            med["holds"] = holds(med, rate)
            med["runs"] = [{k: r.get(k) for k in (*_KEYS, "worker_us_per_pose")} for r in rs]
            step[side] = med
            failed[side] = 0 if med["holds"] else failed[side] + 1
            if med["holds"]:
                best[side] = rate
        steps.append(step)
        print(_line(name, step), flush=True)
    out = {"steps": steps, "knee_raw": best["raw"], "knee_service": best["service"]}
    if best["raw"] and best["service"]:
        out["ratio"] = best["service"] / best["raw"]
    print(f"{name}: knee (highest rate with zero loss): raw zenoh {_rate(best['raw'])}, through posedot {_rate(best['service'])}"
          + (f", ratio {out['ratio']:.2f}" if "ratio" in out else ""), flush=True)
    return out


def stages(runs: list) -> str:
    """The worker's µs a pose per stage, medians over the runs."""
    got = [r["worker_us_per_pose"] for r in runs if r.get("worker_us_per_pose")]
    if not got:
        return "n/a"
    keys = [k for k in got[0] if k != "poses"]
    return ", ".join(f"{k} {statistics.median(g[k] for g in got if g[k] is not None):.2f}" for k in keys)


def _rate(r) -> str:
    return "none of the rates" if r is None else f"{r:,.0f} poses/s"


def _line(name: str, step: dict) -> str:
    parts = [f"{name} at {step['rate']:,.0f} poses/s:"]
    for side in ("raw", "service"):
        if side in step:
            m = step[side]
            parts.append(f"{side} received {m['received_per_s']:,.0f}/s, lost {m['lost']:.0f}, p50 {m['latency_ms_p50']:.1f} ms"
                         f"{' (in the service p99 %.2f ms)' % m['processing_ms_p99'] if side == 'service' and m['processing_ms_p99'] == m['processing_ms_p99'] else ''}"
                         f" -> {'holds' if m['holds'] else 'does not hold'}"
                         f"{'; worker us a pose: ' + stages(m['runs']) if side == 'service' else ''};")
    return " ".join(parts)
