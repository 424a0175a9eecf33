"""The posedot command line: the parser, and one-line errors instead of tracebacks."""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys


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


def _smoothing(text: str):
    return text if text == "adaptive" else _floats(2, "--smoothing (or adaptive)")(text)


def _names(n: int, what: str):
    def parse(text: str):
        names = tuple(v.strip() for v in text.split(","))
        if len(names) != n or not all(names):
            raise argparse.ArgumentTypeError(f"{what} takes {n} comma-separated column names, got {text!r}")
        return names

    return parse


def _number(ok, expected: str):
    """An argparse type: a float for which ok() holds, else an error saying what was expected."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return v

    return parse


_positive = _number(lambda v: v > 0, "a positive number of seconds")
_fraction = _number(lambda v: 0 <= v <= 1, "a fraction from 0 to 1")
_finite = _number(math.isfinite, "a number of seconds")
_non_negative = _number(lambda v: 0 <= v < math.inf, "a number of seconds >= 0")


def _float_list(text: str) -> list[float]:
    return [_positive(v) for v in text.split(",")]


def _version() -> str:
    from . import __version__

    return f"posedot {__version__}"


def _add_input_args(p, gyro: bool = False) -> None:
    """How to read a recording: its format, column names, quaternion order and units."""
    from .recordings import NS_PER, POSITION_UNITS

    p.add_argument("--format", choices=("csv", "tum", "euroc", "bag"), help="the input's format (default: told from the file)")
    p.add_argument("--columns", metavar="NAME=COLUMN,...",
                   help="posedot CSV: the file's names for t (or t_ns), px, py, pz, qw, qx, qy, qz, e.g. t=Time,px=X,qw=QW")
    p.add_argument("--quat-order", choices=("wxyz", "xyzw"),
                   help="positional formats (TUM): the order of the quaternion fields (TUM's own: xyzw); named columns are read by name")
    p.add_argument("--position-unit", choices=tuple(POSITION_UNITS), default="m", help="the file's positions (default m)")
    p.add_argument("--time-unit", choices=tuple(NS_PER), default="s", help="the file's times in a t column (default s; t_ns is ns by name)")


def _offset(text: str):
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds or auto, got {text!r}") from None


def _add_time_alignment(p, what: str) -> None:
    p.add_argument("--t-offset", type=_offset, default="auto", metavar="S|auto",
                   help=f"seconds added to the {what}'s times; auto (default): the lag that best lines up |gyro| with |ω|")
    p.add_argument("--t-max-diff", type=_positive, default=0.01, metavar="S",
                   help=f"the {what} is interpolated at the estimates' times where its nearest sample is within S (default 0.01)")


def _add_method_args(p, several: bool = False) -> None:
    """--method and the smoother's --lag, --max-lag and --smoothing."""
    if several:
        p.add_argument("--method", type=_methods, default=["window"], metavar="window,smoother",
                       help="the methods to compare: the paper's window (one row per --window) and/or the smoother")
    else:
        p.add_argument("--method", choices=("window", "smoother"), default="window",
                       help="the paper's sliding window (default) or the fixed-lag smoother")
    p.add_argument("--lag", type=_non_negative, metavar="S", help="smoother: seconds of poses after each one that it uses (default 0.06)")
    p.add_argument("--max-lag", type=_non_negative, metavar="S",
                   help="smoother, adaptive: the longest its lag grows to with the time scales (default 0.5; --lag: fixed)")
    p.add_argument("--smoothing", type=_smoothing, metavar="TP,TO|adaptive",
                   help="smoother: adaptive (default: time scales from 0.012,0.007 s up to 32x, following the motion), "
                        "or fixed time scales of position and orientation, s")


def _methods(text: str) -> list[str]:
    names = text.split(",")
    for n in names:
        if n not in ("window", "smoother"):
            raise argparse.ArgumentTypeError(f"expected window and/or smoother, comma-separated, got {n!r}")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="posedot", description="Body-frame velocities and accelerations from motion-capture poses.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("estimate", help="estimate a recorded pose file offline")
    p.add_argument("input", help="recording: posedot CSV (header t or t_ns, px, py, pz, qw, qx, qy, qz), TUM, EuRoC, or a ROS 1/2 bag")
    _add_input_args(p)
    p.add_argument("--topic", help="bags: the PoseStamped, TransformStamped or tf topic, e.g. /vicon/drone/pose")
    p.add_argument("--frame", help="bags, tf topics: the child frame id to take")
    p.add_argument("-o", "--output", required=True, help="CSV to write, one row per input row; - for standard output; "
                   "OUT.mcap or OUT.db3: a ROS 2 bag in the directory OUT (twist, accel, odom and imu topics)")
    win = p.add_mutually_exclusive_group()
    win.add_argument("--window", type=_positive, help="regression window Δt in seconds (default 0.1)")
    win.add_argument("--window-samples", type=int, metavar="N",
                     help="instead of --window: N samples (odd when centered), for uniformly sampled data")
    p.add_argument("--mode", choices=("centered", "causal"), default="centered",
                   help="window placement (default centered); with the smoother, causal is lag 0 (the filter alone)")
    _add_method_args(p)
    p.add_argument("--imu-lever-arm", type=_floats(3, "--imu-lever-arm"), metavar="X,Y,Z", help="add a virtual IMU at this body-frame position (m)")
    p.add_argument("--imu-orientation", type=_floats(4, "--imu-orientation"), metavar="W,X,Y,Z", help="the virtual IMU's orientation relative to the body")
    p.add_argument("--imu-time-offset", type=_finite, metavar="S",
                   help="stamp the virtual IMU's readings on a real IMU's clock, t - S (S as posedot compare prints it: "
                   "added to the IMU's times; a lag of 4.3 ms is -0.0043); adds a column imu_t (or imu_t_ns)")
    p.add_argument("--on-error", choices=("raise", "skip"), default="raise", help="a malformed row stops the run (raise) or is skipped (skip)")
    p.add_argument("--min-estimated", type=_fraction, default=0.5, metavar="FRACTION",
                   help="exit 3, writing nothing, when fewer of the rows are estimated (default 0.5)")
    p.set_defaults(func=_lazy("posedot.offline", "cmd_estimate"))

    c = sub.add_parser("compare", help="compare omega with a gyroscope, and the specific force with an accelerometer, recorded in the same file")
    c.add_argument("input", help="CSV with the pose columns, gyroscope columns (body frame, rad/s) and optionally accelerometer columns")
    _add_input_args(c)
    c.add_argument("--window", type=_float_list, default=[0.02, 0.03, 0.05, 0.1], help="comma-separated windows, s (default 0.02,0.03,0.05,0.1)")
    c.add_argument("--mode", choices=("centered", "causal"), default="centered")
    _add_method_args(c, several=True)
    c.add_argument("--gyro-columns", type=lambda s: tuple(s.split(",")), default=("gx", "gy", "gz"), metavar="GX,GY,GZ")
    c.add_argument("--accel-columns", type=_names(3, "--accel-columns"), metavar="AX,AY,AZ",
                   help="the accelerometer's columns (body frame, m/s²), compared with the specific force (eq. 47) "
                   "(default ax,ay,az, when the file has them)")
    _add_time_alignment(c, "gyroscope")
    c.set_defaults(func=_lazy("posedot.offline", "cmd_compare"))

    from posedot_service.commands import add_service_commands

    add_service_commands(sub, _positive, _add_input_args)

    pl = sub.add_parser("plot", help="draw v, omega, a, alpha with σ bands; with --reference, a virtual IMU against a real one")
    pl.add_argument("result", help="output of posedot estimate")
    pl.add_argument("-o", "--output", required=True, help="image to write (.png, .svg, .pdf)")
    pl.add_argument("--reference", help="CSV with t and gyroscope gx,gy,gz (rad/s) and accelerometer ax,ay,az (m/s²), e.g. BROAD")
    _add_time_alignment(pl, "reference")
    pl.set_defaults(func=_lazy("posedot.offline", "cmd_plot"))

    b = sub.add_parser("bench", help="run a benchmark and print its figures")
    b.add_argument("suite", choices=("core", "service", "store", "slow"),
                   help="what to measure: the numerical core, the service end to end, the durable history's writes, or "
                        "accuracy on slow motion with a real mocap's noise (--input)")
    b.add_argument("--repeat", type=int, default=5, help="runs per figure; the median is quoted (default 5)")
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke test")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b.add_argument("--case", action="append", metavar="NAME", help="service: run only this case (repeatable; default: all but the knees): per_pose_36k, per_pose_100k, "
                        "frames_300k, latency_20k, puts, knee_per_pose, knee_frames (the rate stepped to the highest with zero loss)")
    b.add_argument("--duration", type=float, metavar="S", help="service: seconds of load per run, instead of each case's own")
    b.add_argument("--input", action="append", metavar="FILE", help="slow: a BROAD-format CSV whose rest-phase noise to use (repeatable)")
    b.add_argument("--warmup", type=float, default=1.0, metavar="S",
                   help="service: seconds of load before the measured ones, left out of the latency figures (default 1)")
    b.set_defaults(func=_bench)
    return parser


def _lazy(module: str, name: str):
    """A command's function, imported only when it runs."""
    return lambda args: getattr(importlib.import_module(module), name)(args)


def _bench(args) -> int:
    from .offline import CommandError

    if args.suite == "service":
        from posedot_service import bench as service_bench

        return service_bench.main(args)
    if args.suite == "store":
        from posedot_service import bench_store

        return bench_store.main(args)
    if args.suite == "slow":
        from . import bench_slow

        return bench_slow.main(args)
    try:
        import scipy  # noqa: F401 - the baseline that bench core compares with
    except ImportError:
        raise CommandError("bench core compares with scipy's savgol_filter, which is not installed: pip install 'posedot[bench]'") from None
    from . import bench

    return bench.main(args)


def main(argv=None) -> int:
    from .offline import CommandError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CommandError as exc:
        print(f"posedot {args.command}: {exc}", file=sys.stderr)
        return exc.code
    except BrokenPipeError:  # `posedot query ... | head`: the reader left; as Python's docs advise, no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
