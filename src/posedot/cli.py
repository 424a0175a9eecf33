"""The posedot command line."""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _floats(n: int, what: str):
    def parse(text: str):
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"{what} takes {n} comma-separated numbers, got {text!r}")
        return vals

    return parse


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return v


def cmd_estimate(args) -> int:
    from . import VirtualImu, estimate
    from .batch import Estimates
    from .csvio import CsvError, read_pose_csv, write_estimates_csv

    try:
        imu = None
        if args.imu_lever_arm is not None or args.imu_orientation is not None:
            imu = VirtualImu(lever_arm=args.imu_lever_arm or (0, 0, 0), orientation=args.imu_orientation or (1, 0, 0, 0))
        table = read_pose_csv(args.input, quat_order=args.quat_order, on_error=args.on_error)
    except (CsvError, ValueError) as exc:
        print(f"posedot estimate: {exc}", file=sys.stderr)
        return 2
    kept = np.flatnonzero(~table.skipped)
    est = estimate(
        table.t[kept],
        np.nan_to_num(table.p[kept]),
        np.where(table.present[kept, None], table.q[kept], [1.0, 0, 0, 0]),
        window=args.window,
        mode=args.mode,
        valid=table.present[kept],
    )
    full = Estimates.empty(len(table.t_text), est.window, est.mode)
    for name in ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha", "n", "valid"):
        getattr(full, name)[kept] = getattr(est, name)
    write_estimates_csv(args.output, table, full, imu.measure(full) if imu else None)
    n = len(table.t_text)
    dropouts = int((~table.present & ~table.skipped).sum())
    print(
        f"posedot estimate: {n} rows, {int(full.valid.sum())} estimated, {dropouts} dropouts, "
        f"{int(table.skipped.sum())} skipped -> {args.output}",
        file=sys.stderr,
    )
    for msg in table.problems[:5]:
        print(f"  skipped {msg}", file=sys.stderr)
    if len(table.problems) > 5:
        print(f"  ... and {len(table.problems) - 5} more", file=sys.stderr)
    return 0


def cmd_bench(args) -> int:
    from . import bench

    return bench.main(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="posedot", description="Body-frame velocities and accelerations from motion-capture poses."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("estimate", help="estimate a recorded pose file offline")
    p.add_argument("input", help="CSV with a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz")
    p.add_argument("-o", "--output", required=True, help="CSV to write, one row per input row")
    p.add_argument("--window", type=_positive, default=0.1, help="regression window Δt in seconds (default 0.1)")
    p.add_argument("--mode", choices=("centered", "causal"), default="centered", help="window placement (default centered)")
    p.add_argument("--quat-order", choices=("wxyz", "xyzw"), default="wxyz", help="order of the qw..qz columns' values")
    p.add_argument("--imu-lever-arm", type=_floats(3, "--imu-lever-arm"), metavar="X,Y,Z", help="add a virtual IMU at this body-frame position (m)")
    p.add_argument("--imu-orientation", type=_floats(4, "--imu-orientation"), metavar="W,X,Y,Z", help="the virtual IMU's orientation relative to the body")
    p.add_argument("--on-error", choices=("raise", "skip"), default="raise", help="a malformed row stops the run (raise) or is skipped (skip)")
    p.set_defaults(func=cmd_estimate)

    b = sub.add_parser("bench", help="run a benchmark and print its figures")
    b.add_argument("suite", choices=("core",), help="what to measure")
    b.add_argument("--repeat", type=int, default=5, help="runs per figure; the median is quoted (default 5)")
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke test")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b.set_defaults(func=cmd_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
