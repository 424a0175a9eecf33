"""The offline commands: estimate a recording, compare it with its gyroscope, plot the result.

Each checks what it will write before the work, reads the recording in SI units
(recordings.read_poses), and says why, with a non-zero exit, when the result
would not be a measurement: nothing (or too little) estimated, a bad file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

EXIT_BAD_INPUT = 2  # the file, a flag or a setting is wrong: nothing was done
EXIT_TOO_FEW = 3  # read fine, but too few rows could be estimated to call it a result


class CommandError(Exception):
    """A one-line failure of a command: its message and exit code."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.code = code


def check_output(path: str, suffixes: tuple[str, ...], stdout_ok: bool = True) -> None:
    """Refuse, before any work, an output that cannot be written: an unknown extension or a missing folder."""
    if path == "-" and stdout_ok:
        return
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        other = " (or - for standard output)" if stdout_ok else ""
        raise CommandError(f"-o {path}: unknown extension {out.suffix or '(none)'!r}; write {', '.join(suffixes)}{other}")
    folder = out.parent
    if not folder.is_dir():
        raise CommandError(f"-o {path}: folder {folder} does not exist")


def read_for_estimate(args, extra_columns=()):
    """The recording as arrays estimate() takes: (table, kept rows, t, p, q, present); CommandError if unreadable."""
    from .recordings import CsvError, implausible, read_poses

    try:
        table = read_poses(
            args.input, format=args.format, quat_order=args.quat_order, on_error=getattr(args, "on_error", "raise"),
            extra_columns=extra_columns, topic=getattr(args, "topic", None), frame=getattr(args, "frame", None),
            columns=args.columns, position_unit=args.position_unit, time_unit=args.time_unit,
        )
    except (CsvError, ValueError, OSError) as exc:
        raise CommandError(str(exc)) from None
    for warning in implausible(table):
        print(f"posedot {args.command}: warning: {args.input}: {warning}", file=sys.stderr)
    kept = np.flatnonzero(~table.skipped)
    present = table.present[kept]
    p = np.where(present[:, None], table.p[kept], 0.0)
    q = np.where(present[:, None], table.q[kept], [1.0, 0.0, 0.0, 0.0])
    return table, kept, table.t[kept], p, q, present


def too_few(args, table, est, present) -> str | None:
    """Why the estimates are too few to be a result (under --min-estimated of the rows), or None."""
    from .diagnose import median_period, smallest_window

    n = len(table.t_text)
    done = int(est.valid.sum())
    if n and done >= args.min_estimated * n and done > 0:
        return None
    skipped, dropouts = int(table.skipped.sum()), int((~table.present & ~table.skipped).sum())
    least = 5 if est.method == "smoother" else 3
    short = int((present & (est.n < least)).sum())
    degenerate = int((present & (est.n >= least) & ~est.valid).sum())
    where = "in their segment" if est.method == "smoother" else "in their window"
    why = [f"{k} {what}" for k, what in ((skipped, "skipped as malformed"), (dropouts, "dropouts"),
                                          (short, f"with fewer than {least} samples {where}"), (degenerate, "with a degenerate window"))
           if k]
    msg = f"{args.input}: {done} of {n} rows estimated, under --min-estimated {args.min_estimated:g}"
    msg += f" ({'; '.join(why)})" if why else ""
    period = median_period(est.t, present)
    if period > 0:
        msg += f". The median rate is {1 / period:.4g} Hz ({period:.3g} s a sample)"
        if short and args.window_samples is None and est.method == "window":
            best = smallest_window(est.t, present, args.mode)
            used = est.window
            msg += f"; a window of {used:g} s holds too few" + (f"; the smallest that estimates most rows is {best:g} s: try --window {best:g}"
                                                               if best is not None else
                                                               "; no window estimates most rows: dropouts or gaps leave pieces of fewer than 3 samples")
    return msg + ". Nothing written."


def cmd_estimate(args) -> int:
    from . import VirtualImu, estimate
    from .batch import Estimates
    from .recordings import write_estimates_csv

    check_output(args.output, (".csv", ".mcap", ".db3"))
    imu = None
    if args.imu_lever_arm is not None or args.imu_orientation is not None:
        imu = VirtualImu(lever_arm=args.imu_lever_arm or (0, 0, 0), orientation=args.imu_orientation or (1, 0, 0, 0),
                         time_offset=args.imu_time_offset or 0.0)
    elif args.imu_time_offset is not None:
        raise CommandError("--imu-time-offset needs a virtual IMU: give --imu-lever-arm or --imu-orientation")
    table, kept, t, p, q, present = read_for_estimate(args)
    try:
        est = estimate(t, p, q, mode=args.mode, valid=present, **method_settings(args, args.method, args.window))
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    reason = too_few(args, table, est, present)
    if reason is not None:
        raise CommandError(reason, EXIT_TOO_FEW)
    full = est  # one row per input row already, unless rows were skipped
    if len(kept) < len(table.t_text):
        full = Estimates.empty(len(table.t_text), est.window, est.mode, t=table.t, window_samples=est.window_samples,
                               method=est.method)
        for name in ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha", "n", "valid"):
            getattr(full, name)[kept] = getattr(est, name)
    if args.output != "-" and Path(args.output).suffix.lower() in (".mcap", ".db3"):
        return _write_bag(args, est, t, imu)
    write_estimates_csv(sys.stdout if args.output == "-" else args.output, table, full, imu.measure(full) if imu else None,
                        imu_time=args.imu_time_offset is not None)
    n = len(table.t_text)
    dropouts = int((~table.present & ~table.skipped).sum())
    where = "standard output" if args.output == "-" else args.output
    print(f"posedot estimate: {n} rows, {int(full.valid.sum())} estimated, {dropouts} dropouts, "
          f"{int(table.skipped.sum())} skipped -> {where}", file=sys.stderr)
    for msg in table.problems[:5]:
        print(f"  skipped {msg}", file=sys.stderr)
    if len(table.problems) > 5:
        print(f"  ... and {len(table.problems) - 5} more", file=sys.stderr)
    return 0


def _write_bag(args, est, t, imu) -> int:
    """The estimates as a ROS 2 bag (rosbags), stamped with the poses' capture times."""
    try:
        from .recordings.bag_writer import bag_dir, write_estimates_bag
    except ImportError:
        raise CommandError("-o: writing a ROS 2 bag needs rosbags: pip install 'posedot[bags]'") from None
    t_ns = t if t.dtype.kind in "iu" else np.round(t * 1e9).astype(np.int64)
    body = args.frame or Path(args.input).stem.replace(".", "_") or "body"
    try:
        count = write_estimates_bag(args.output, est, t_ns, body, imu=imu)
    except (FileExistsError, OSError) as exc:
        raise CommandError(f"-o {args.output}: {exc}") from None
    print(f"posedot estimate: {len(t)} poses, {int(est.valid.sum())} estimated -> {count} messages on /posedot/{body}/* "
          f"in the bag {bag_dir(args.output)}/", file=sys.stderr)
    return 0


def _file_columns(path) -> set[str]:
    """The names in a CSV's header line (empty if it cannot be read: the reader then says why)."""
    import csv

    try:
        with open(path, newline="") as fh:
            return {h.strip() for h in next(csv.reader(fh), [])}
    except (OSError, UnicodeDecodeError, csv.Error):
        return set()


def method_settings(args, method: str, window) -> dict:
    """estimate()'s keywords for a method; --lag, --max-lag and --smoothing belong to the smoother alone."""
    window_samples = getattr(args, "window_samples", None)
    if method == "smoother":
        if window is not None or window_samples is not None:
            raise CommandError("--method smoother takes --lag, --max-lag and --smoothing, not --window or --window-samples")
        return _smoother_settings(args)
    if _smoother_args(args):
        raise CommandError("--lag, --max-lag and --smoothing apply to --method smoother")
    return {"window": window, "window_samples": window_samples}


def _smoother_args(args) -> bool:
    return args.lag is not None or args.max_lag is not None or args.smoothing is not None


def _smoother_settings(args) -> dict:
    return {"method": "smoother", "lag": args.lag, "max_lag": args.max_lag, "smoothing": args.smoothing}


def _lag(args, what: str, secs, est, ours, theirs) -> float:
    """The offset to add to a sensor's times: --t-offset, or estimated from |ours| against |theirs| (CommandError if it cannot be)."""
    from .align import estimate_offset

    if args.t_offset != "auto":
        return float(args.t_offset)
    offset = estimate_offset(secs[est.valid], ours[est.valid], secs, theirs)
    if not np.isfinite(offset):
        raise CommandError(f"{args.input}: cannot estimate the {what}'s time offset (too few samples); give --t-offset", EXIT_TOO_FEW)
    return offset


def cmd_compare(args) -> int:
    from . import VirtualImu, estimate
    from .align import interpolate_at
    from .compare import compare_accel, compare_gyro
    from .timebase import seconds

    accel_columns = args.accel_columns
    if accel_columns is None:  # the default: compared when the file has them
        accel_columns = ("ax", "ay", "az") if {"ax", "ay", "az"} <= _file_columns(args.input) else ()
    table, kept, t, p, q, present = read_for_estimate(args, extra_columns=(*args.gyro_columns, *accel_columns))
    gyro = np.stack([table.extra[c][kept] for c in args.gyro_columns], axis=1)
    accel = np.stack([table.extra[c][kept] for c in accel_columns], axis=1) if accel_columns else None
    secs = seconds(t)
    rows, offsets = [], {}
    if "smoother" not in args.method and _smoother_args(args):
        raise CommandError("--lag, --max-lag and --smoothing apply to --method smoother")
    runs = [(f"{w:g}", {"window": w}) for w in args.window] if "window" in args.method else []
    if "smoother" in args.method:
        runs.append(("smoother", _smoother_settings(args)))
    for w, settings in runs:
        try:
            est = estimate(t, p, q, mode=args.mode, valid=present, **settings)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        if not offsets:  # once, from the first window's estimates
            offsets["gyro"] = _lag(args, "gyroscope", secs, est, est.omega, gyro)
            if accel is not None:
                offsets["accel"] = _lag(args, "accelerometer", secs, est, VirtualImu().measure(est).accel, accel)
        c = compare_gyro(est, interpolate_at(secs + offsets["gyro"], gyro, secs, args.t_max_diff))
        if c.samples == 0:
            raise CommandError(f"{args.input}: no sample could be compared at window {w} (no valid estimate beside a gyroscope reading)",
                               EXIT_TOO_FEW)
        f = compare_accel(est, interpolate_at(secs + offsets["accel"], accel, secs, args.t_max_diff)) if accel is not None else None
        rows.append((w, c, f))
    _print_gyro(args, offsets["gyro"], rows)
    if accel is not None:
        _print_accel(args, accel_columns, offsets["accel"], rows)
    return 0


def _print_gyro(args, offset, rows) -> None:
    how = "as given" if args.t_offset != "auto" else "estimated from |ω| against |gyro|"
    print(f"{args.input}: omega vs gyroscope ({','.join(args.gyro_columns)}), bias removed as the median difference, segment ends excluded")
    print(f"  gyroscope times shifted by {offset * 1e3:+.2f} ms ({how}; --t-offset S sets it)")
    print(f"  {'window s':>9} {'samples':>8} {'RMS rad/s':>10} {'in ±2σ':>7}   per axis x, y, z          bias x, y, z")
    for w, c, _ in rows:
        axes = ", ".join(f"{v:.3f}" for v in c.rms_axis)
        bias = ", ".join(f"{v:+.4f}" for v in c.bias)
        print(f"  {w:>9} {c.samples:>8d} {c.rms:>10.3f} {100 * c.coverage:>6.1f}%   {axes:<24}  {bias}")
    print("  in ±2σ: residuals inside twice posedot's σ. σ is the fit's statistical error under white noise, not the error "
          "against an IMU (lag, correlated noise and model bias are not in it): see the README's common mistakes")


def _print_accel(args, columns, offset, rows) -> None:
    how = "as given" if args.t_offset != "auto" else "estimated from |f| against |accel|, apart from the gyroscope's"
    print(f"{args.input}: specific force (eq. 47) vs accelerometer ({','.join(columns)}), its lever arm and a constant bias "
          "fitted by least squares per window, segment ends excluded")
    print(f"  accelerometer times shifted by {offset * 1e3:+.2f} ms ({how}; --t-offset S sets it)")
    print(f"  {'window s':>9} {'samples':>8} {'RMS m/s²':>10}   per axis x, y, z          lever arm x, y, z (mm)   bias x, y, z")
    for w, _, f in rows:
        axes = ", ".join(f"{v:.3f}" for v in f.rms_axis)
        lever = ", ".join(f"{1e3 * v:+.1f}" for v in f.lever_arm) if np.isfinite(f.lever_arm).all() else "not determined"
        bias = ", ".join(f"{v:+.3f}" for v in f.bias)
        print(f"  {w:>9} {f.samples:>8d} {f.rms:>10.3f}   {axes:<24}  {lever:<23}  {bias}")


def cmd_plot(args) -> int:
    check_output(args.output, (".png", ".svg", ".pdf"), stdout_ok=False)
    try:
        from .plot import plot
    except ImportError:
        raise CommandError("needs matplotlib: pip install 'posedot[plot]'") from None
    try:
        figures = plot(args.result, args.output, args.reference, args.t_offset, args.t_max_diff)
    except ImportError:
        raise CommandError("needs matplotlib: pip install 'posedot[plot]'") from None
    except (OSError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    for title, f in figures.items():  # the accelerometer's offset is estimated apart from the gyroscope's
        how = f"estimated from {f['offset_from']}" if f["offset_estimated"] else "as given"
        print(f"reference times shifted by {f['offset'] * 1e3:+.2f} ms for the {title.split(' vs ')[0]} ({how}; --t-offset S sets it)")
    for title, f in figures.items():
        rms = ", ".join(f"{a} {v:.4f}" for a, v in zip("xyz", f["rms"]))
        print(f"{title}: RMS error per axis (median bias removed, {f['samples']} samples): {rms}")
    print(f"posedot plot: wrote {args.output}", file=sys.stderr)
    return 0
