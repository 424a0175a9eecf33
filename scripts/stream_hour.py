"""Streaming output equals batch output, within 1e-9 of scale, for one hour at 1 kHz on Unix-epoch timestamps.

Run: python scripts/stream_hour.py [--minutes 60] [--rate 1000] [--window 0.05]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import posedot
from posedot import quaternion as quat
from posedot.synthetic import jittered_times, truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--window", type=float, default=0.05)
    ap.add_argument("--mode", choices=("centered", "causal"), default="centered")
    ap.add_argument("--chunk", type=int, default=1000, help="poses per push_many call")
    args = ap.parse_args()
    n = int(args.minutes * 60 * args.rate)
    rng = np.random.default_rng(0)
    t = 1_700_000_000.0 + jittered_times(n, args.rate, seed=1)
    tr = truth(t - t[0], speed=0.3)
    p = tr["p"] + 3e-4 * rng.standard_normal((n, 3))
    q = quat.multiply(tr["q"], quat.from_rotvec(1e-3 * rng.standard_normal((n, 3))))
    q *= np.where(rng.random(n) < 0.1, -1.0, 1.0)[:, None]
    t0 = time.perf_counter()
    batch = posedot.estimate(t, p, q, window=args.window, mode=args.mode)
    t1 = time.perf_counter()
    s = posedot.StreamingEstimator(window=args.window, mode=args.mode)
    parts = []
    for i in range(0, n, args.chunk):
        up = s.push_many(t[i : i + args.chunk].tolist(), p[i : i + args.chunk], q[i : i + args.chunk])
        assert not up.rejected
        parts.append(up.estimates)
    parts.append(s.flush())
    t2 = time.perf_counter()
    st = posedot.Estimates.concat(parts, args.window, args.mode)
    ok = np.array_equal(st.t, batch.t) and np.array_equal(st.valid, batch.valid) and np.array_equal(st.n, batch.n)
    worst = 0.0
    for k in ("v", "omega", "a", "alpha", "v_world", "a_world"):
        a, b = getattr(batch, k), getattr(st, k)
        rel = float(np.nanmax(np.abs(a - b)) / np.nanmax(np.abs(a)))
        worst = max(worst, rel)
        print(f"{k:>8}: max |stream - batch| / max |batch| = {rel:.2e}")
    print(f"{n} poses ({args.minutes:g} min at {args.rate:g} Hz, t from {t[0]:.0f} s): batch {t1 - t0:.1f} s, stream {t2 - t1:.1f} s")
    passed = ok and worst <= 1e-9
    print("PASS" if passed else "FAIL", f"(bound 1e-9, worst {worst:.2e}; times/valid/n identical: {ok})")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
