"""posedot plot on a real recording: the figure is written and the printed RMS is the comparison's."""

import struct
from pathlib import Path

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
    ref = [float(v.strip(",")) for v in line.split()[3:6]]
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
