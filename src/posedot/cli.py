"""The posedot command line."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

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


def cmd_serve(args) -> int:
    from posedot_service.run import serve

    return serve(args.config, args.zenoh_config, args.listen, args.connect)


class _NoService(RuntimeError):
    pass


def _with_session(args, command: str, work) -> int:
    """Run work(session) on a client session; exit code 1 when --wait found no service."""
    try:
        session = _client_session(args, command)
    except _NoService as exc:
        print(exc, file=sys.stderr)
        return 1
    try:
        return work(session)
    finally:
        session.close()


def _client_session(args, command: str):
    """A zenoh session for the client commands: --zenoh-config, or a peer on --connect/--listen."""
    import zenoh

    from posedot_service.zconfig import zenoh_config

    session = zenoh.open(zenoh_config(file=args.zenoh_config, listen=args.listen or (), connect=args.connect or ()))
    if getattr(args, "wait", 0):
        deadline = time.monotonic() + args.wait
        while not [r for r in session.liveliness().get("posedot/@alive/*") if r.ok]:
            if time.monotonic() > deadline:
                session.close()
                raise _NoService(f"posedot {command}: no posedot service answered within {args.wait:g} s")
            time.sleep(0.2)
    time.sleep(0.5)  # let the session reach its peers before the first put or get
    return session


def cmd_replay(args) -> int:
    from posedot_service.tools import replay

    from .recordings import CsvError

    body = args.body or Path(args.input).stem

    def work(session) -> int:
        try:
            sent = replay(session, args.input, body, key=args.key, speed=args.speed, loop=args.loop, format=args.format)
        except (CsvError, ValueError) as exc:
            print(f"posedot replay: {exc}", file=sys.stderr)
            return 2
        print(f"posedot replay: sent {sent} poses of {body} on {args.key.replace('{body}', body)}", file=sys.stderr)
        return 0

    return _with_session(args, "replay", work)


def cmd_query(args) -> int:
    from posedot_service.tools import query, write_messages

    def work(session) -> int:
        selector, msgs, errors = query(
            session, args.body, prefix=args.prefix, last=args.last, start=args.start, end=args.end,
            window=args.window, mode=args.mode, limit=args.limit,
        )
        for e in errors:
            print(f"posedot query: {selector}: {e}", file=sys.stderr)
        if errors and not msgs:
            return 2
        if not msgs:
            print(f"posedot query: {selector}: no estimates (is the body right, and the range inside the history?)", file=sys.stderr)
            return 1
        write_messages(msgs, args.format)
        return 0

    return _with_session(args, "query", work)


def cmd_watch(args) -> int:
    from posedot_service.tools import watch

    def work(session) -> int:
        watch(session, prefix=args.prefix, interval=args.interval, count=args.count)
        return 0

    return _with_session(args, "watch", work)


def cmd_simulate(args) -> int:
    from posedot_service.simulator import simulate

    def work(session) -> int:
        sent = simulate(
            session,
            bodies=args.bodies,
            rate=args.rate,
            duration=args.duration,
            noise_mm=args.noise_mm,
            noise_deg=args.noise_deg,
            dropout=args.dropout,
            flip=args.flip,
            frames=args.frames,
            key=args.key,
            frame_key=args.frame_key,
            with_truth=not args.no_truth,
            seed=args.seed,
            echo=args.echo,
        )
        print(f"posedot simulate: sent {sent} poses", file=sys.stderr)
        return 0

    return _with_session(args, "simulate", work)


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


def _client_args(p) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", help="zenoh's own JSON5 configuration")
    p.add_argument("--wait", type=float, default=0.0, metavar="S", help="first wait up to S seconds for a posedot service to be alive")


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

    sv = sub.add_parser("serve", help="run the zenoh service")
    sv.add_argument("--config", help="posedot settings, TOML (see config/posedot.toml)")
    sv.add_argument("--zenoh-config", help="zenoh's own JSON5 configuration, honoured as given")
    sv.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    sv.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to, e.g. tcp/router:7447 (repeatable)")
    sv.set_defaults(func=cmd_serve)

    sm = sub.add_parser("simulate", help="publish simulated mocap poses (and their truth) on zenoh")
    sm.add_argument("--bodies", type=int, default=3)
    sm.add_argument("--rate", type=_positive, default=200.0, help="poses per second per body")
    sm.add_argument("--duration", type=_positive, default=None, help="seconds (default: until interrupted)")
    sm.add_argument("--noise-mm", type=float, default=0.2, help="position noise, mm (1 σ)")
    sm.add_argument("--noise-deg", type=float, default=0.1, help="orientation noise, degrees (1 σ)")
    sm.add_argument("--dropout", type=float, default=0.0, help="probability that a pose is lost (valid: false)")
    sm.add_argument("--flip", type=float, default=0.0, help="probability that a quaternion's sign is flipped")
    sm.add_argument("--frames", action="store_true", help="publish frames of all bodies on the frame key")
    sm.add_argument("--key", default="mocap/{body}/pose")
    sm.add_argument("--frame-key", default="mocap/frame")
    sm.add_argument("--no-truth", action="store_true", help="do not publish sim/<body>/truth")
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--echo", action="store_true", help="print, once a second, the estimates received against the truth")
    _client_args(sm)
    sm.set_defaults(func=cmd_simulate)

    rp = sub.add_parser("replay", help="publish a recording to the live service, at its own pace or faster")
    rp.add_argument("input", help="recording: posedot CSV, TUM or EuRoC")
    rp.add_argument("--body", help="body name (default: the file's name)")
    rp.add_argument("--speed", type=float, default=1.0, help="pace factor; 0 sends as fast as possible (default 1)")
    rp.add_argument("--loop", action="store_true", help="start over at the end, timestamps shifted to keep increasing")
    rp.add_argument("--format", choices=("csv", "tum", "euroc"))
    rp.add_argument("--key", default="mocap/{body}/pose")
    _client_args(rp)
    rp.set_defaults(func=cmd_replay)

    qy = sub.add_parser("query", help="ask a running service for a body's history, or re-estimate it")
    qy.add_argument("body")
    span = qy.add_mutually_exclusive_group()
    span.add_argument("--last", metavar="DURATION", help="e.g. 10s, 500ms, 2m (Unix-epoch streams)")
    span.add_argument("--from", dest="start", metavar="TIME", help="seconds in the stream's time base, RFC3339 or now(-10s)")
    qy.add_argument("--to", dest="end", metavar="TIME")
    qy.add_argument("--window", type=_positive, help="re-estimate the range with this window (s)")
    qy.add_argument("--mode", choices=("centered", "causal"))
    qy.add_argument("--limit", type=int)
    qy.add_argument("--format", choices=("csv", "json"), default="csv")
    qy.add_argument("--prefix", default="posedot")
    _client_args(qy)
    qy.set_defaults(func=cmd_query)

    pl = sub.add_parser("plot", help="draw v, omega, a, alpha with σ bands; with --reference, a virtual IMU against a real one")
    pl.add_argument("result", help="output of posedot estimate")
    pl.add_argument("-o", "--output", required=True, help="image to write (PNG, SVG, PDF by extension)")
    pl.add_argument("--reference", help="CSV with t and gyroscope gx,gy,gz (rad/s) and accelerometer ax,ay,az (m/s²), e.g. BROAD")
    pl.set_defaults(func=cmd_plot)

    wt = sub.add_parser("watch", help="a live table of the bodies a running service estimates")
    wt.add_argument("--interval", type=_positive, default=0.25, help="seconds between refreshes (default 0.25)")
    wt.add_argument("--count", type=int, help="refresh this many times, then stop (default: until Ctrl-C)")
    wt.add_argument("--prefix", default="posedot")
    _client_args(wt)
    wt.set_defaults(func=cmd_watch)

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
    if args.command in ("simulate", "replay", "query", "watch") and not args.connect and not args.listen and not args.zenoh_config:
        args.connect = ["tcp/127.0.0.1:7447"]
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
