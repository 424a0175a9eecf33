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
        header = [h.strip() for h in next(reader)]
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
    if "t" in cols:
        return cols["t"]
    if "t_ns" in cols:
        return cols["t_ns"] * 1e-9
    raise ValueError(f"{path}: no t or t_ns column")


def rms_against(result: dict, reference: dict, ours: str, theirs: str):
    """Per-axis RMS of reference - ours at common times, after removing the median difference (bias)."""
    t_r, t_f = result["_t"], reference["_t"]
    index = {round(float(v), 9): i for i, v in enumerate(t_f)}
    pairs = [(i, index.get(round(float(v), 9))) for i, v in enumerate(t_r)]
    pairs = [(i, j) for i, j in pairs if j is not None]
    a = np.stack([result[f"{ours}_{c}"][[i for i, _ in pairs]] for c in AXES], axis=1)
    b = np.stack([reference[f"{theirs}{c}"][[j for _, j in pairs]] for c in AXES], axis=1)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1) & (result["valid"][[i for i, _ in pairs]] > 0)
    d = b[ok] - a[ok]
    d = d - np.median(d, axis=0)
    return np.sqrt(np.mean(d**2, axis=0)), int(ok.sum()), np.array([i for i, _ in pairs])[ok], np.array([j for _, j in pairs])[ok]


def plot(result_path, output_path, reference_path=None) -> dict:
    """Draw the figure into output_path; return the RMS figures printed with a reference (empty without)."""
    import matplotlib.pyplot as plt

    fig, figures = draw(result_path, reference_path)
    fig.savefig(output_path, dpi=110)
    plt.close(fig)
    return figures


def draw(result_path, reference_path=None):
    """(the matplotlib figure, the RMS figures against the reference): one panel per quantity, then one per IMU sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = _read_columns(result_path)
    res["_t"] = _time(res, result_path)
    for name, _, _ in QUANTITIES:
        missing = [f"{name}_{c}" for c in AXES if f"{name}_{c}" not in res]
        if missing:
            raise ValueError(f"{result_path}: not a posedot estimate file (no {', '.join(missing)})")
    ref = None
    if reference_path is not None:
        ref = _read_columns(reference_path)
        ref["_t"] = _time(ref, reference_path)
    panels = list(QUANTITIES)
    extra = []
    if ref is not None:
        if all(f"g{c}" in ref for c in AXES):
            extra.append(("omega", "g", "gyroscope vs ω", "rad/s"))
        if all(f"a{c}" in ref for c in AXES) and all(f"imu_accel_{c}" in res for c in AXES):
            extra.append(("imu_accel", "a", "accelerometer vs virtual IMU specific force", "m/s²"))
    t0 = np.nanmin(res["_t"])
    t = res["_t"] - t0
    valid = res.get("valid", np.ones_like(t)) > 0
    fig, axes = plt.subplots(len(panels) + len(extra), 1, figsize=(11, 2.6 * (len(panels) + len(extra))), sharex=True)
    for ax, (name, title, unit) in zip(axes, panels):
        for c, color in zip(AXES, COLORS):
            y = np.where(valid, res[f"{name}_{c}"], np.nan)
            ax.plot(t, y, color=color, lw=0.8, label=f"{c}")
            sig = res.get(f"sigma_{name}_{c}")
            if sig is not None:
                ax.fill_between(t, y - 2 * sig, y + 2 * sig, color=color, alpha=0.25, lw=0)
        ax.set_title(f"{title}, ±2σ band")
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", ncols=3, fontsize=8)
        ax.grid(alpha=0.3)
    figures = {}
    for ax, (ours, theirs, title, unit) in zip(axes[len(panels) :], extra):
        rms, n, i_r, i_f = rms_against(res, ref, ours, theirs)
        figures[title] = {"rms": rms, "samples": n}
        for c, color in zip(AXES, COLORS):
            ax.plot(ref["_t"][i_f] - t0, ref[f"{theirs}{c}"][i_f], color=color, lw=2.2, alpha=0.3, label=f"IMU {c}")
            ax.plot(t[i_r], res[f"{ours}_{c}"][i_r], color=color, lw=0.7, label=f"posedot {c}")
        ax.set_title(f"{title} — RMS (bias removed) x {rms[0]:.3f}, y {rms[1]:.3f}, z {rms[2]:.3f} {unit}")
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", ncols=6, fontsize=7)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"time since the first pose (s); t0 = {t0:.6g} s")
    fig.suptitle(Path(result_path).name)
    fig.tight_layout()
    return fig, figures
