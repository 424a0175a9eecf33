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


def _float_list(text: str) -> list[float]:
    vals = [_positive(v) for v in text.split(",")]
    return vals


def cmd_estimate(args) -> int:
    from . import VirtualImu, estimate
    from .batch import Estimates
    from .recordings import CsvError, write_estimates_csv

    try:
        imu = None
        if args.imu_lever_arm is not None or args.imu_orientation is not None:
            imu = VirtualImu(lever_arm=args.imu_lever_arm or (0, 0, 0), orientation=args.imu_orientation or (1, 0, 0, 0))
        table, kept, t, p, q, present = _read_for_estimate(
            args.input, args.quat_order, args.on_error, format=args.format, topic=args.topic, frame=args.frame
        )
    except (CsvError, ValueError) as exc:
        print(f"posedot estimate: {exc}", file=sys.stderr)
        return 2
    try:
        est = estimate(t, p, q, window=args.window, window_samples=args.window_samples, mode=args.mode, valid=present)
    except ValueError as exc:
        print(f"posedot estimate: {exc}", file=sys.stderr)
        return 2
    full = Estimates.empty(len(table.t_text), est.window, est.mode, window_samples=est.window_samples)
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


def _read_for_estimate(path, quat_order="wxyz", on_error="raise", extra_columns=(), format=None, topic=None, frame=None):
    """A recording as arrays estimate() takes: (table, kept rows, t, p, q, present)."""
    from .recordings import read_poses

    table = read_poses(path, format=format, quat_order=quat_order, on_error=on_error, extra_columns=extra_columns, topic=topic, frame=frame)
    kept = np.flatnonzero(~table.skipped)
    present = table.present[kept]
    p = np.where(present[:, None], table.p[kept], 0.0)
    q = np.where(present[:, None], table.q[kept], [1.0, 0.0, 0.0, 0.0])
    return table, kept, table.t[kept], p, q, present


def cmd_compare(args) -> int:
    from . import estimate
    from .compare import compare_gyro
    from .recordings import CsvError

    try:
        table, kept, t, p, q, present = _read_for_estimate(args.input, args.quat_order, extra_columns=args.gyro_columns)
    except (CsvError, ValueError) as exc:
        print(f"posedot compare: {exc}", file=sys.stderr)
        return 2
    gyro = np.stack([table.extra[c][kept] for c in args.gyro_columns], axis=1)
    print(f"{args.input}: omega vs gyroscope ({','.join(args.gyro_columns)}), bias removed as the median difference, segment ends excluded")
    print(f"  {'window s':>9} {'samples':>8} {'RMS rad/s':>10}   per axis x, y, z          bias x, y, z")
    for w in args.window:
        est = estimate(t, p, q, window=w, mode=args.mode, valid=present)
        c = compare_gyro(est, gyro)
        axes = ", ".join(f"{v:.3f}" for v in c.rms_axis)
        bias = ", ".join(f"{v:+.4f}" for v in c.bias)
        print(f"  {w:>9g} {c.samples:>8d} {c.rms:>10.3f}   {axes:<24}  {bias}")
    return 0


def cmd_plot(args) -> int:
    try:
        from .plot import plot
    except ImportError:
        print("posedot plot: needs matplotlib: pip install 'posedot[plot]'", file=sys.stderr)
        return 2
    try:
        figures = plot(args.result, args.output, args.reference)
    except ImportError:
        print("posedot plot: needs matplotlib: pip install 'posedot[plot]'", file=sys.stderr)
        return 2
    except (OSError, ValueError, StopIteration) as exc:
        print(f"posedot plot: {exc}", file=sys.stderr)
        return 2
    for title, f in figures.items():
        rms = ", ".join(f"{a} {v:.4f}" for a, v in zip("xyz", f["rms"]))
        print(f"{title}: RMS error per axis (median bias removed, {f['samples']} samples): {rms}")
    print(f"posedot plot: wrote {args.output}", file=sys.stderr)
    return 0


def cmd_bench(args) -> int:
    if args.suite == "service":
        from posedot_service import bench as service_bench

        return service_bench.main(args)
    from . import bench

    return bench.main(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="posedot", description="Body-frame velocities and accelerations from motion-capture poses."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("estimate", help="estimate a recorded pose file offline")
    p.add_argument("input", help="recording: posedot CSV (header t or t_ns, px, py, pz, qw, qx, qy, qz), TUM, EuRoC, or a ROS 1/2 bag")
    p.add_argument("--format", choices=("csv", "tum", "euroc", "bag"), help="the input's format (default: told from the file)")
    p.add_argument("--topic", help="bags: the PoseStamped, TransformStamped or tf topic, e.g. /vicon/drone/pose")
    p.add_argument("--frame", help="bags, tf topics: the child frame id to take")
    p.add_argument("-o", "--output", required=True, help="CSV to write, one row per input row")
    win = p.add_mutually_exclusive_group()
    win.add_argument("--window", type=_positive, help="regression window Δt in seconds (default 0.1)")
    win.add_argument("--window-samples", type=int, metavar="N",
                     help="instead of --window: N samples (odd when centered), for uniformly sampled data")
    p.add_argument("--mode", choices=("centered", "causal"), default="centered", help="window placement (default centered)")
    p.add_argument("--quat-order", choices=("wxyz", "xyzw"), default="wxyz", help="order of the qw..qz columns' values")
    p.add_argument("--imu-lever-arm", type=_floats(3, "--imu-lever-arm"), metavar="X,Y,Z", help="add a virtual IMU at this body-frame position (m)")
    p.add_argument("--imu-orientation", type=_floats(4, "--imu-orientation"), metavar="W,X,Y,Z", help="the virtual IMU's orientation relative to the body")
    p.add_argument("--on-error", choices=("raise", "skip"), default="raise", help="a malformed row stops the run (raise) or is skipped (skip)")
    p.set_defaults(func=cmd_estimate)

    c = sub.add_parser("compare", help="compare omega with a gyroscope recorded in the same file")
    c.add_argument("input", help="CSV with the pose columns and gyroscope columns (body frame, rad/s)")
    c.add_argument("--window", type=_float_list, default=[0.02, 0.03, 0.05, 0.1], help="comma-separated windows, s (default 0.02,0.03,0.05,0.1)")
    c.add_argument("--mode", choices=("centered", "causal"), default="centered")
    c.add_argument("--quat-order", choices=("wxyz", "xyzw"), default="wxyz")
    c.add_argument("--gyro-columns", type=lambda s: tuple(s.split(",")), default=("gx", "gy", "gz"), metavar="GX,GY,GZ")
    c.set_defaults(func=cmd_compare)

    from posedot_service.commands import add_service_commands

    add_service_commands(sub, _positive)

    pl = sub.add_parser("plot", help="draw v, omega, a, alpha with σ bands; with --reference, a virtual IMU against a real one")
    pl.add_argument("result", help="output of posedot estimate")
    pl.add_argument("-o", "--output", required=True, help="image to write (PNG, SVG, PDF by extension)")
    pl.add_argument("--reference", help="CSV with t and gyroscope gx,gy,gz (rad/s) and accelerometer ax,ay,az (m/s²), e.g. BROAD")
    pl.set_defaults(func=cmd_plot)

    b = sub.add_parser("bench", help="run a benchmark and print its figures")
    b.add_argument("suite", choices=("core", "service"), help="what to measure: the numerical core, or the service end to end")
    b.add_argument("--repeat", type=int, default=5, help="runs per figure; the median is quoted (default 5)")
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke test")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b.add_argument("--case", action="append", metavar="NAME", help="service: run only this case (repeatable; default: all)")
    b.add_argument("--duration", type=float, metavar="S", help="service: seconds of load per run, instead of each case's own")
    b.add_argument("--warmup", type=float, default=1.0, metavar="S",
                   help="service: seconds of load before the measured ones, left out of the latency figures (default 1)")
    b.set_defaults(func=cmd_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
