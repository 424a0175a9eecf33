"""`posedot plot`: estimates over time with their σ bands, and a virtual IMU against a real one.

matplotlib is an optional dependency: pip install 'posedot[plot]'.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

QUANTITIES = [
    ("v", "velocity v (body)", "m/s"),
    ("omega", "angular velocity ω (body)", "rad/s"),
    ("a", "acceleration a (body)", "m/s²"),
    ("alpha", "angular acceleration α (body)", "rad/s²"),
]
AXES = "xyz"
COLORS = ("tab:red", "tab:green", "tab:blue")


def _read_columns(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        first = next(reader, None)
        if first is None:
            raise ValueError(f"{path}: the file is empty")
        header = [h.strip() for h in first]
        rows = [r for r in reader if r]
    cols = {}
    for k, name in enumerate(header):
        vals = []
        for r in rows:
            try:
                vals.append(float(r[k]))
            except (ValueError, IndexError):
                vals.append(np.nan)
        cols[name] = np.array(vals)
    return cols


def _time(cols: dict, path) -> np.ndarray:
    """Seconds from the time column: t, or t_ns, t_us, t_ms (as posedot estimate writes them with --time-unit)."""
    from .recordings import NS_PER

    if "t" in cols:
        return cols["t"]
    for unit, ns in NS_PER.items():
        if f"t_{unit}" in cols:
            return cols[f"t_{unit}"] * (ns * 1e-9)
    raise ValueError(f"{path}: no time column (t, t_ns, t_us or t_ms)")


def rms_against(result: dict, reference: dict, ours: str, theirs: str, offset: float, max_diff: float):
    """Per-axis RMS of reference - ours, the reference interpolated at our times (its own shifted by offset),
    after removing the median difference (bias): (rms, samples, their rows in result, the reference there)."""
    from .align import interpolate_at

    a = np.stack([result[f"{ours}_{c}"] for c in AXES], axis=1)
    b = interpolate_at(reference["_t"] + offset, np.stack([reference[f"{theirs}{c}"] for c in AXES], axis=1), result["_t"], max_diff)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1) & (result["valid"] > 0)
    d = b[ok] - a[ok]
    d = d - np.median(d, axis=0) if ok.any() else d
    rms = np.sqrt(np.mean(d**2, axis=0)) if ok.any() else np.full(3, np.nan)
    return rms, int(ok.sum()), np.flatnonzero(ok), b[ok]


def reference_offset(result: dict, reference: dict, t_offset) -> tuple[float, bool]:
    """(the offset to add to the reference's times, whether it was estimated): t_offset as given, or with
    "auto" from |ω| against |gyro| when the reference has a gyroscope (else 0)."""
    if t_offset == "auto" and not all(f"g{c}" in reference for c in AXES):
        return 0.0, False
    return _offset(result, reference, t_offset, "omega_", "g", "reference's")


def accel_offset(result: dict, reference: dict, t_offset) -> tuple[float, bool]:
    """The offset for the reference's accelerometer: t_offset as given, or with "auto" its own, from |f|
    (the virtual IMU's specific force) against |accel|: an IMU's accelerometer and gyroscope can lag differently."""
    return _offset(result, reference, t_offset, "imu_accel_", "a", "reference accelerometer's")


def _offset(result: dict, reference: dict, t_offset, ours: str, theirs: str, what: str) -> tuple[float, bool]:
    from .align import estimate_offset

    if t_offset != "auto":
        return float(t_offset), False
    ok = result["valid"] > 0
    mine = np.stack([result[f"{ours}{c}"] for c in AXES], axis=1)
    offset = estimate_offset(result["_t"][ok], mine[ok], reference["_t"], np.stack([reference[f"{theirs}{c}"] for c in AXES], axis=1))
    if not np.isfinite(offset):
        raise ValueError(f"cannot estimate the {what} time offset: too few samples overlap in time (give --t-offset)")
    return offset, True


def plot(result_path, output_path, reference_path=None, t_offset="auto", t_max_diff: float = 0.01) -> dict:
    """Draw the figure into output_path; return the RMS figures printed with a reference (empty without).

    The reference is associated by time: interpolated at the estimates' times where
    its nearest sample is within t_max_diff, after adding t_offset (s, or "auto") to its times.
    """
    import matplotlib.pyplot as plt

    fig, figures = draw(result_path, reference_path, t_offset, t_max_diff)
    fig.savefig(output_path, dpi=110)
    plt.close(fig)
    return figures


def draw(result_path, reference_path=None, t_offset="auto", t_max_diff: float = 0.01):
    """(the matplotlib figure, the RMS figures against the reference): one panel per quantity, then one per IMU sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = _read_columns(result_path)
    if not res or not len(next(iter(res.values()))):
        raise ValueError(f"{result_path}: no rows to plot")
    res["_t"] = _time(res, result_path)
    for name, _, _ in QUANTITIES:
        missing = [f"{name}_{c}" for c in AXES if f"{name}_{c}" not in res]
        if missing:
            raise ValueError(f"{result_path}: not a posedot estimate file (no {', '.join(missing)})")
    res.setdefault("valid", np.ones_like(res["_t"]))
    ref, offset, estimated = None, 0.0, False
    if reference_path is not None:
        ref = _read_columns(reference_path)
        ref["_t"] = _time(ref, reference_path)
        offset, estimated = reference_offset(res, ref, t_offset)
    panels = list(QUANTITIES)
    extra = []
    if ref is not None:
        if all(f"g{c}" in ref for c in AXES):
            extra.append(("omega", "g", "gyroscope vs ω", "rad/s", offset, estimated, "|ω| against |gyro|"))
        if all(f"a{c}" in ref for c in AXES) and all(f"imu_accel_{c}" in res for c in AXES):
            extra.append(("imu_accel", "a", "accelerometer vs virtual IMU specific force", "m/s²",
                          *accel_offset(res, ref, t_offset), "|f| against |accel|"))
    t0 = np.nanmin(res["_t"])
    t = res["_t"] - t0
    valid = res["valid"] > 0
    fig, axes = plt.subplots(len(panels) + len(extra), 1, figsize=(11, 2.6 * (len(panels) + len(extra))), sharex=True)
    for ax, (name, title, unit) in zip(axes, panels):
        for c, color in zip(AXES, COLORS):
            y = np.where(valid, res[f"{name}_{c}"], np.nan)
            ax.plot(t, y, color=color, lw=0.8, label=f"{c}")
            sig = res.get(f"sigma_{name}_{c}")
            if sig is not None:
                ax.fill_between(t, y - 2 * sig, y + 2 * sig, color=color, alpha=0.25, lw=0,
                                label="±2σ: the fit's error under white noise, not the error against an IMU" if c == "z" else None)
        ax.set_title(f"{title}, ±2σ band")
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", ncols=3, fontsize=8)
        ax.grid(alpha=0.3)
    figures = {}
    for ax, (ours, theirs, title, unit, offset, estimated, how) in zip(axes[len(panels) :], extra):
        rms, n, rows, theirs_there = rms_against(res, ref, ours, theirs, offset, t_max_diff)
        if n == 0:
            raise ValueError(f"{reference_path}: no reference sample within --t-max-diff {t_max_diff:g} s of a valid estimate")
        figures[title] = {"rms": rms, "samples": n, "offset": offset, "offset_estimated": estimated, "offset_from": how}
        for k, (c, color) in enumerate(zip(AXES, COLORS)):
            ax.plot(t[rows], theirs_there[:, k], color=color, lw=2.2, alpha=0.3, label=f"IMU {c}")
            ax.plot(t[rows], res[f"{ours}_{c}"][rows], color=color, lw=0.7, label=f"posedot {c}")
        ax.set_title(f"{title}, reference shifted {offset * 1e3:+.2f} ms — RMS (bias removed) x {rms[0]:.3f}, y {rms[1]:.3f}, "
                     f"z {rms[2]:.3f} {unit}")
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", ncols=6, fontsize=7)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"time since the first pose (s); t0 = {t0:.6g} s")
    fig.suptitle(Path(result_path).name)
    fig.tight_layout()
    return fig, figures
