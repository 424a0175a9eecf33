"""`posedot bench core`: the figures quoted in the README.

Every figure is a median over --repeat runs; competing variants run
interleaved in the same process, so their ratio is measured side by side.
"""

from __future__ import annotations

import json
import platform
import statistics
import time

import numba
import numpy as np

from . import StreamingEstimator, estimate, paper
from .synthetic import jittered_times, truth


def _median_times(funcs: dict, repeat: int) -> dict:
    times = {k: [] for k in funcs}
    for f in funcs.values():  # warm-up: compilation, page faults
        f()
    for _ in range(repeat):
        for k, f in funcs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def bench_streaming(repeat: int, quick: bool) -> dict:
    """µs per StreamingEstimator.push, pose by pose at 1 kHz in steady state: the window method at windows of
    10 / 100 / 1000 samples (centred: flat in the window), and both methods in both modes (window 0.02 s, the
    smoother's default lag). Each run pushes the same poses into a fresh estimator filled first; the cases
    run interleaved, the first round a warm-up."""
    rate = 1000.0
    n = 5000 if quick else 20000
    t = jittered_times(n + 3000, rate, seed=1)
    tr = truth(t)
    rows = [(float(t[i]), tr["p"][i], tr["q"][i]) for i in range(len(t))]

    def run(**kw):
        def timed():
            s = StreamingEstimator(**kw)
            for r in rows[:3000]:  # fill the window first: steady state only
                s.push(*r)
            t0 = time.perf_counter()
            for r in rows[3000:]:
                s.push(*r)
            return time.perf_counter() - t0

        return timed

    windows = {10: 0.01, 100: 0.1, 1000: 1.0}
    cases = {f"window_{k}": run(window=w) for k, w in windows.items()}
    from .smoother_settings import DEFAULT_SMOOTHING

    for method, kw in (("window", {"window": 0.02}), ("smoother", {"method": "smoother", "smoothing": DEFAULT_SMOOTHING})):
        for mode in ("centered", "causal"):
            cases[f"{method}_{mode}"] = run(mode=mode, **kw)
    times = {k: [] for k in cases}
    for _ in range(repeat + 1):
        for k, f in cases.items():
            times[k].append(f())
    us = {k: statistics.median(v[1:]) / n * 1e6 for k, v in times.items()}
    per_pose = {k: us[f"window_{k}"] for k in windows}
    return {
        "poses": n,
        "rate_hz": rate,
        "us_per_pose": per_pose,
        "max_over_min": max(per_pose.values()) / min(per_pose.values()),
        "us_per_push": {k: v for k, v in us.items() if not k[len("window_"):].isdigit()},
    }


BATCH_WINDOWS = (11, 21, 31, 51, 101, 201)  # samples: the range, at 1 kHz


def bench_batch(repeat: int, quick: bool) -> dict:
    """posedot's batch on one thread and on all, beside savgol_filter (d1 + d2 of the 7 channels on a
    uniform grid: the anchor), interleaved, at each window of BATCH_WINDOWS samples."""
    from scipy.signal import savgol_filter

    n = 100_000 if quick else 1_000_000
    rate = 1000.0
    t = jittered_times(n, rate, seed=2)  # non-uniform timestamps for posedot
    tr = truth(t)
    p, q = tr["p"], tr["q"]
    x = np.concatenate([p, q], axis=1)
    threads = numba.get_num_threads()
    out = {"poses": n, "rate_hz": rate, "threads": threads, "windows": {}}
    for length in BATCH_WINDOWS:
        window = (length - 1) / rate  # the same span: length samples on the grid

        def ours(window=window):
            estimate(t, p, q, window=window)

        def ours_one_thread(window=window):
            numba.set_num_threads(1)
            try:
                estimate(t, p, q, window=window)
            finally:
                numba.set_num_threads(threads)

        def savgol(length=length):
            savgol_filter(x, length, 2, deriv=1, delta=1 / rate, axis=0)
            savgol_filter(x, length, 2, deriv=2, delta=1 / rate, axis=0)

        m = _median_times({"posedot": ours, "posedot_1": ours_one_thread, "savgol": savgol}, repeat)
        out["windows"][str(length)] = {
            "window_s": window,
            "posedot_s": m["posedot"],
            "posedot_1thread_s": m["posedot_1"],
            "savgol_s": m["savgol"],
            "ratio_savgol_over_posedot": m["savgol"] / m["posedot"],
            "ratio_savgol_over_posedot_1thread": m["savgol"] / m["posedot_1"],
        }
    return out


def bench_smoother(repeat: int, quick: bool) -> dict:
    """µs per pose of method="smoother" beside the window method's, interleaved: batch, the compiled streaming path
    (the service's: 1000 poses a push), and StreamingEstimator.push pose by pose."""
    from .multistream import MultiStreamingEstimator
    from .smoother import MultiSmoother
    from .smoother_settings import DEFAULT_SMOOTHING as FIXED

    n = 100_000 if quick else 1_000_000
    t = jittered_times(n, 285.714, seed=5)  # BROAD's rate, where the defaults were tuned
    tr = truth(t)
    p, q = tr["p"], tr["q"]
    zero = np.zeros(1000, np.int64)

    def compiled(make):
        def run():
            engine = make()
            for i in range(0, n, 1000):
                engine.push(zero[: len(t[i:i + 1000])], t[i:i + 1000], p[i:i + 1000], q[i:i + 1000])
        return run

    def one_by_one(**kw):
        rows = [(float(t[i]), p[i], q[i]) for i in range(20_000)]

        def run():
            s = StreamingEstimator(**kw)
            for r in rows:
                s.push(*r)
        return run

    cases = {
        "batch_window": lambda: estimate(t, p, q, window=0.02),
        "batch_smoother": lambda: estimate(t, p, q, method="smoother", smoothing=FIXED),
        "batch_smoother_adaptive": lambda: estimate(t, p, q, method="smoother"),
        "compiled_window": compiled(lambda: MultiStreamingEstimator(1, window=0.02)),
        "compiled_smoother": compiled(lambda: MultiSmoother(1, smoothing=FIXED)),
        "compiled_smoother_causal": compiled(lambda: MultiSmoother(1, mode="causal", smoothing=FIXED)),
        "compiled_smoother_lag_0.5": compiled(lambda: MultiSmoother(1, lag=0.5, smoothing=FIXED)),  # 143 samples in the lag
        "compiled_smoother_adaptive": compiled(lambda: MultiSmoother(1)),
        "push_window": one_by_one(window=0.02),
        "push_smoother": one_by_one(method="smoother", smoothing=FIXED),
    }
    m = _median_times(cases, repeat)
    per = {k: v / (20_000 if k.startswith("push") else n) * 1e6 for k, v in m.items()}
    return {"poses": n, "rate_hz": 285.714, "window_s": 0.02, "us_per_pose": per}


def bench_literal(repeat: int, quick: bool) -> dict:
    n = 500 if quick else 2000
    t = jittered_times(n, 1000.0, seed=3)
    tr = truth(t)
    T = [(tuple(tr["p"][i]), tuple(tr["q"][i]), float(t[i])) for i in range(n)]
    m = _median_times(
        {
            "posedot": lambda: estimate(t, tr["p"], tr["q"], window=0.1),
            "literal": lambda: paper.pose_time_sequence_regression(T, 0.1),
        },
        max(1, repeat // 2),
    )
    return {"poses": n, "window_samples": 101, "posedot_s": m["posedot"], "literal_s": m["literal"], "speedup": m["literal"] / m["posedot"]}


def bench_csv(repeat: int, quick: bool) -> dict:
    """`posedot estimate` of a CSV, read to written, against the estimate alone, on the same poses."""
    import contextlib
    import io
    import os
    import subprocess
    import sys
    import tempfile

    from .cli import main as cli_main
    from .recordings.fastformat import format_rows

    n = 100_000 if quick else 1_000_000
    t = jittered_times(n, 1000.0, seed=4)
    tr = truth(t)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "poses.csv"), os.path.join(tmp, "estimates.csv")
        with open(src, "wb") as fh:
            fh.write(b"t,px,py,pz,qw,qx,qy,qz\n")
            fh.write(format_rows([f"{v:.6f}" for v in t], np.zeros((n, 0), np.int64), np.concatenate([tr["p"], tr["q"]], axis=1)))

        argv = ["estimate", src, "-o", dst, "--window", "0.02"]

        def command():
            with contextlib.redirect_stderr(io.StringIO()):
                if cli_main(argv) != 0:
                    raise RuntimeError("posedot estimate failed")

        def process():  # a new interpreter: imports and numba's first-use set-up too
            subprocess.run([sys.executable, "-m", "posedot", *argv], check=True, capture_output=True)

        cases = {"command": command, "estimate": lambda: estimate(t, tr["p"], tr["q"], window=0.02), "process": process}
        m = _median_times(cases, max(1, repeat // 2))
        size = os.path.getsize(src)
    return {"rows": n, "bytes": size, "command_s": m["command"], "estimate_s": m["estimate"], "process_s": m["process"]}


def main(args) -> int:
    repeat = max(1, args.repeat)
    result = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "cpu": platform.processor() or platform.machine()},
        "repeat": repeat,
        "streaming": bench_streaming(repeat, args.quick),
        "batch": bench_batch(repeat, args.quick),
        "smoother": bench_smoother(repeat, args.quick),
        "literal": bench_literal(repeat, args.quick),
        "csv": bench_csv(repeat, args.quick),
    }
    s = result["streaming"]
    print(f"streaming, us per StreamingEstimator.push, pose by pose (median of {repeat}, {s['poses']} poses at "
          f"{s['rate_hz']:g} Hz):")
    for k, v in s["us_per_pose"].items():
        print(f"  window {k:>5} samples: {v:7.2f} us")
    print(f"  max/min: {s['max_over_min']:.3f}")
    u = s["us_per_push"]
    print(f"  window 0.02 s: centred {u['window_centered']:.2f}, causal {u['window_causal']:.2f} us; "
          f"smoother (lag 0.06 s, fixed time scales): centred {u['smoother_centered']:.2f}, causal {u['smoother_causal']:.2f} us")
    b = result["batch"]
    print(f"batch, {b['poses']} poses at {b['rate_hz']:g} Hz, s (median of {repeat}); posedot: non-uniform t, the full "
          f"estimate with sigma; savgol_filter: uniform grid, d1 + d2 of 7 channels; ratio = savgol / posedot:")
    for length, r in b["windows"].items():
        print(f"  {length:>4} samples: posedot {r['posedot_1thread_s']:.3f} on 1 thread, {r['posedot_s']:.3f} on {b['threads']}; "
              f"savgol {r['savgol_s']:.3f}; ratio {r['ratio_savgol_over_posedot_1thread']:.2f} on 1 thread, "
              f"{r['ratio_savgol_over_posedot']:.2f} on {b['threads']}")
    sm = result["smoother"]
    u = sm["us_per_pose"]
    print(f"smoother (default lag 0.06 s; fixed time scales 0.012, 0.007 s, and adaptive, the default) beside the window "
          f"(0.02 s), us per pose, {sm['poses']} poses at {sm['rate_hz']:g} Hz:")
    print(f"  batch: smoother {u['batch_smoother']:.3f} (adaptive {u['batch_smoother_adaptive']:.3f}), window "
          f"{u['batch_window']:.3f} (window on {numba.get_num_threads()} threads)")
    print(f"  compiled streaming, 1000 poses a push: smoother {u['compiled_smoother']:.3f} (causal {u['compiled_smoother_causal']:.3f}), "
          f"window {u['compiled_window']:.3f}; smoother at lag 0.5 s (143 samples in the lag) "
          f"{u['compiled_smoother_lag_0.5']:.3f}, adaptive {u['compiled_smoother_adaptive']:.3f}")
    print(f"  StreamingEstimator.push, pose by pose: smoother {u['push_smoother']:.2f}, window {u['push_window']:.2f}")
    lit = result["literal"]
    print(
        f"literal transcription, {lit['poses']} poses, window 0.1 s: {lit['literal_s']:.2f} s vs posedot {lit['posedot_s'] * 1e3:.2f} ms: "
        f"speed-up {lit['speedup']:.0f}x"
    )
    c = result["csv"]
    print(f"posedot estimate of a {c['rows']}-row CSV ({c['bytes'] / 1e6:.0f} MB), read to written, window 0.02 s: "
          f"{c['command_s']:.2f} s, of which the estimate alone {c['estimate_s']:.2f} s; as a new process {c['process_s']:.2f} s "
          f"(median of {max(1, repeat // 2)})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0
