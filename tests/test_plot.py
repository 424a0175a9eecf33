"""posedot plot on a real recording: the figure is written and the printed RMS is the comparison's."""

import struct
from pathlib import Path

import numpy as np
import pytest

from test_cli import run

DATA = Path(__file__).parent / "data"
pytest.importorskip("matplotlib")


def _png_size(path):
    head = Path(path).read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_plot_with_reference_prints_the_gyroscope_rms(tmp_path):
    result = tmp_path / "r.csv"
    run("estimate", DATA / "broad_15_excerpt.csv", "-o", result, "--window", "0.02", "--imu-lever-arm", "0,0,0")
    fig = tmp_path / "fig.png"
    proc = run("plot", result, "--reference", DATA / "broad_15_excerpt.csv", "-o", fig)
    width, height = _png_size(fig)
    assert width > 800 and height > 1200  # six panels
    gyro = [ln for ln in proc.stdout.splitlines() if ln.startswith("gyroscope vs ω")][0]
    rms = [float(v.split()[1]) for v in gyro.split(": ")[-1].split(", ")]
    # the same numbers posedot compare gives (per axis, bias removed), to the segment ends it skips
    line = [ln for ln in run("compare", DATA / "broad_15_excerpt.csv", "--window", "0.02").stdout.splitlines() if ln.strip().startswith("0.02")][0]
    ref = [float(v.strip(",")) for v in line.split()[4:7]]  # window, samples, RMS, in ±2σ, then per axis
    assert rms == pytest.approx(ref, abs=0.005)
    assert any(ln.startswith("accelerometer vs virtual IMU") for ln in proc.stdout.splitlines())


def test_plot_without_reference_and_bad_input(tmp_path):
    result = tmp_path / "r.csv"
    run("estimate", DATA / "broad_07_excerpt.csv", "-o", result)
    fig = tmp_path / "fig.png"
    run("plot", result, "-o", fig)
    assert _png_size(fig)[1] > 800
    proc = run("plot", DATA / "broad_07_excerpt.csv", "-o", fig, check=False)
    assert proc.returncode == 2 and "not a posedot estimate file" in proc.stderr


def test_each_panel_draws_the_estimates_and_their_bands(tmp_path):
    from posedot.plot import AXES, QUANTITIES, draw
    from posedot.recordings import read_pose_csv

    result = tmp_path / "r.csv"
    run("estimate", DATA / "broad_07_excerpt.csv", "-o", result, "--window", "0.03", "--imu-lever-arm", "0,0,0")
    fig, figures = draw(result, DATA / "broad_07_excerpt.csv")
    axes = fig.axes
    assert len(axes) == len(QUANTITIES) + 2 and set(figures) == {"gyroscope vs ω", "accelerometer vs virtual IMU specific force"}
    cols = np.genfromtxt(result, delimiter=",", names=True)
    valid = cols["valid"] > 0
    tab = read_pose_csv(DATA / "broad_07_excerpt.csv")
    t = tab.t - tab.t.min()
    for ax, (name, title, _) in zip(axes, QUANTITIES):
        assert ax.get_title() == f"{title}, ±2σ band"
        lines = ax.get_lines()
        assert [ln.get_label() for ln in lines] == list(AXES)
        for ln, c in zip(lines, AXES):
            y = np.where(valid, cols[f"{name}_{c}"], np.nan)
            np.testing.assert_allclose(ln.get_xdata(), t, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(ln.get_ydata(), y)
        tops = [max(path.vertices[:, 1].max() for path in band.get_paths()) for band in ax.collections]
        want = [np.nanmax(np.where(valid, cols[f"{name}_{c}"] + 2 * cols[f"sigma_{name}_{c}"], np.nan)) for c in AXES]
        np.testing.assert_allclose(tops, want, rtol=1e-12)
    gyro_title = axes[len(QUANTITIES)].get_title()
    rms = figures["gyroscope vs ω"]["rms"]
    assert gyro_title.startswith("gyroscope vs ω") and f"x {rms[0]:.3f}" in gyro_title


def test_a_reference_on_other_timestamps_is_associated_by_time(tmp_path):
    """A reference whose clock is 0.5 ms off (no timestamp in common): interpolated, shifted back by --t-offset, or by auto."""
    from posedot.plot import draw

    result = tmp_path / "r.csv"
    run("estimate", DATA / "broad_07_excerpt.csv", "-o", result, "--window", "0.02")
    header, *rows = (line.split(",") for line in (DATA / "broad_07_excerpt.csv").read_text().splitlines())
    shifted = tmp_path / "ref.csv"
    with open(shifted, "w") as fh:
        fh.write(",".join(header) + "\n")
        for r in rows:
            fh.write(",".join([repr(float(r[0]) + 0.0005), *r[1:]]) + "\n")
    title = "gyroscope vs ω"
    _, same = draw(result, DATA / "broad_07_excerpt.csv", t_offset=0.0)
    _, back = draw(result, shifted, t_offset=-0.0005)
    np.testing.assert_allclose(back[title]["rms"], same[title]["rms"], rtol=1e-6)  # the same samples, interpolated at ~1e-14 s
    assert back[title]["samples"] == same[title]["samples"]
    _, auto = draw(result, shifted)  # auto: the IMU's own lag (~4.3 ms) plus the 0.5 ms
    assert auto[title]["offset_estimated"] and -7e-3 < auto[title]["offset"] < -3e-3
    assert auto[title]["rms"].mean() < 0.5 * back[title]["rms"].mean()
    proc = run("plot", result, "--reference", shifted, "-o", tmp_path / "f.png")
    assert "reference times shifted by" in proc.stdout and "estimated from |ω| against |gyro|" in proc.stdout
    with pytest.raises(ValueError, match="no reference sample within --t-max-diff"):
        draw(result, shifted, t_offset=1000.0)
