"""A new user's mistakes: each gives the right answer, or a non-zero exit that says why; never a wrong number with exit 0."""

import importlib.metadata
import re
import subprocess
import sys

import numpy as np
import pytest

import posedot
from posedot.synthetic import jittered_times

from test_cli import DATA, read, run, write_poses

HEADER = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz")
# the constant-acceleration fit of a steady rotation errs by ~(ω Δt)² ω: 1e-5 here; a wrong order gives (-0.5, 0, 0)
OMEGA_TOL = 1e-4


def spin_z(n=400, rate=100.0, w=0.5, speed=1.0, seed=0):
    """A body moving along x at `speed` m/s while turning about z at w rad/s: ω = (0, 0, w) exactly."""
    t = jittered_times(n, rate, seed=seed, t0=10.0)
    half = 0.5 * w * (t - t[0])
    q = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], axis=1)
    p = np.stack([speed * (t - t[0]), 0 * t, 0 * t + 1.0], axis=1)
    return t, p, q


def column(path, name):
    header, rows = read(path)
    return np.array([float(r[header.index(name)]) for r in rows])


def test_named_quaternion_columns_are_read_by_name_and_the_flag_cannot_contradict(tmp_path):
    t, p, q = spin_z()
    src = tmp_path / "ros.csv"  # the columns in ROS order, correctly named
    write_poses(src, [repr(float(v)) for v in t], p, q[:, [1, 2, 3, 0]], header=("t", "px", "py", "pz", "qx", "qy", "qz", "qw"))
    run("estimate", src, "-o", tmp_path / "a.csv")
    wz = column(tmp_path / "a.csv", "omega_z")
    assert np.abs(wz - 0.5).max() < OMEGA_TOL and np.abs(column(tmp_path / "a.csv", "omega_x")).max() < OMEGA_TOL
    run("estimate", src, "-o", tmp_path / "b.csv", "--quat-order", "wxyz")  # agrees with the names: fine
    proc = run("estimate", src, "-o", tmp_path / "c.csv", "--quat-order", "xyzw", check=False)
    assert proc.returncode == 2 and "read by name" in proc.stderr and "--quat-order" in proc.stderr
    assert not (tmp_path / "c.csv").exists()


def test_tum_is_positional_so_the_flag_applies(tmp_path):
    t, p, q = spin_z()
    for order, cols in (("xyzw", [1, 2, 3, 0]), ("wxyz", [0, 1, 2, 3])):
        src = tmp_path / f"{order}.tum"
        with open(src, "w") as fh:
            for k in range(len(t)):
                fh.write(" ".join(repr(float(v)) for v in (t[k], *p[k], *q[k, cols])) + "\n")
        args = ["--quat-order", order] if order == "wxyz" else []  # TUM's own order needs no flag
        run("estimate", src, "-o", tmp_path / f"{order}.csv", *args)
        assert np.abs(column(tmp_path / f"{order}.csv", "omega_z") - 0.5).max() < OMEGA_TOL


def test_millimetres_warn_and_position_unit_gives_metres(tmp_path):
    t, p, q = spin_z()
    src = tmp_path / "mm.csv"
    write_poses(src, [repr(float(v)) for v in t], p * 1000.0, q)
    proc = run("estimate", src, "-o", tmp_path / "raw.csv")
    assert "median speed is 1e+03 m/s" in proc.stderr and "--position-unit" in proc.stderr
    proc = run("estimate", src, "-o", tmp_path / "m.csv", "--position-unit", "mm")
    assert "warning" not in proc.stderr
    np.testing.assert_allclose(column(tmp_path / "m.csv", "v_world_x"), 1.0, rtol=0, atol=1e-9)


@pytest.mark.parametrize("unit, factor, integer", [("ms", 1e3, False), ("us", 1e6, True), ("ns", 1e9, True)])
def test_time_unit_gives_seconds(tmp_path, unit, factor, integer):
    t, p, q = spin_z()
    texts = [str(int(round(v * factor))) for v in t] if integer else [repr(float(v * factor)) for v in t]
    src = tmp_path / f"{unit}.csv"
    write_poses(src, texts, p, q)
    proc = run("estimate", src, "-o", tmp_path / "raw.csv", "--window", "0.05", check=False)
    assert "median time step" in proc.stderr and "--time-unit" in proc.stderr  # read as seconds: implausible, said
    run("estimate", src, "-o", tmp_path / "si.csv", "--time-unit", unit, "--window", "0.05")
    header, rows = read(tmp_path / "si.csv")
    assert header[0] == f"t_{unit}" and [r[0] for r in rows] == texts  # times as written, the unit in the name
    secs = np.array([int(x) for x in texts]) / factor if integer else np.array([float(x) for x in texts]) / factor
    ref = posedot.estimate(secs, p, q, window=0.05)
    np.testing.assert_allclose(column(tmp_path / "si.csv", "omega_z"), ref.omega[:, 2], rtol=1e-9, atol=1e-12)
    named = tmp_path / "named.csv"  # a t_ns column is nanoseconds by its name
    write_poses(named, [str(int(round(v * 1e9))) for v in t], p, q, header=("t_ns", *HEADER[1:]))
    proc = run("estimate", named, "-o", tmp_path / "x.csv", "--time-unit", unit, check=False)
    assert (proc.returncode == 0) if unit == "ns" else (proc.returncode == 2 and "contradicts" in proc.stderr), proc.stderr


def test_columns_map_a_vendor_export(tmp_path):
    t, p, q = spin_z()
    src = tmp_path / "motive.csv"
    write_poses(src, [repr(float(v)) for v in t], p, q, header=("Time", "X", "Y", "Z", "W", "QX", "QY", "QZ"))
    proc = run("estimate", src, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and "--columns" in proc.stderr
    run("estimate", src, "-o", tmp_path / "o.csv", "--columns", "t=Time,px=X,py=Y,pz=Z,qw=W,qx=QX,qy=QY,qz=QZ")
    assert np.abs(column(tmp_path / "o.csv", "omega_z") - 0.5).max() < OMEGA_TOL
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--columns", "time=Time", check=False)
    assert proc.returncode == 2 and "'time' is not one of posedot's names" in proc.stderr
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--columns", "t=Stamp", check=False)
    assert proc.returncode == 2 and "'Stamp', not in the header" in proc.stderr


def test_nothing_estimated_exits_3_with_the_rate_and_a_window_that_works(tmp_path):
    t, p, q = spin_z(rate=100.0)
    src = tmp_path / "in.csv"
    write_poses(src, [repr(float(v)) for v in t], p, q)
    out = tmp_path / "o.csv"
    proc = run("estimate", src, "-o", out, "--window", "0.01", check=False)
    assert proc.returncode == 3 and "0 of 400 rows estimated" in proc.stderr and "Nothing written" in proc.stderr
    rate = float(re.search(r"median rate is (\S+) Hz", proc.stderr).group(1))
    assert 90 < rate < 110 and "try --window" in proc.stderr and not out.exists()  # 100 Hz, jittered by ±20 %
    suggested = re.search(r"try --window (\S+?)\. Nothing", proc.stderr).group(1)
    run("estimate", src, "-o", out, "--window", suggested)
    _, rows = read(out)
    assert sum(int(r[1]) for r in rows) >= 0.9 * len(rows)


def test_tum_stamps_in_ns_read_as_seconds_say_so(tmp_path):
    t, p, q = spin_z()
    src = tmp_path / "ns.tum"
    with open(src, "w") as fh:
        for k in range(len(t)):
            fh.write(" ".join([str(int(round(t[k] * 1e9))), *(repr(float(v)) for v in (*p[k], *q[k, [1, 2, 3, 0]]))]) + "\n")
    proc = run("estimate", src, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 3 and "--time-unit" in proc.stderr and "Hz" in proc.stderr
    run("estimate", src, "-o", tmp_path / "o.csv", "--time-unit", "ns")


def test_most_rows_invalid_exits_3_unless_asked(tmp_path):
    t, p, q = spin_z()
    src = tmp_path / "bad.csv"
    texts = [repr(float(v)) for v in t]
    with open(src, "w") as fh:
        fh.write(",".join(HEADER) + "\n")
        for k in range(len(t)):
            fields = [texts[k], *(repr(float(v)) for v in (*p[k], *q[k]))]
            if k % 3:
                fields[1] = "oops"
            fh.write(",".join(fields) + "\n")
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--on-error", "skip", check=False)
    assert proc.returncode == 3 and "skipped as malformed" in proc.stderr
    run("estimate", src, "-o", tmp_path / "o.csv", "--on-error", "skip", "--min-estimated", "0.2")


def test_outputs_are_checked_before_the_work_and_dash_is_stdout(tmp_path):
    proc = run("estimate", DATA / "broad_15_excerpt.csv", "-o", tmp_path / "missing" / "o.csv", check=False)
    assert proc.returncode == 2 and "does not exist" in proc.stderr and "Traceback" not in proc.stderr
    proc = run("estimate", DATA / "broad_15_excerpt.csv", "-o", tmp_path / "o.txt", check=False)
    assert proc.returncode == 2 and "unknown extension '.txt'" in proc.stderr
    proc = run("estimate", DATA / "broad_15_excerpt.csv", "-o", "-", "--window", "0.02")
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("t,valid,n,") and len(lines) == 6287
    proc = run("plot", DATA / "broad_15_excerpt.csv", "-o", tmp_path / "p.jpeg", check=False)
    assert proc.returncode == 2 and "write .png, .svg, .pdf" in proc.stderr


def test_a_closed_pipe_is_no_traceback():
    cmd = f"{sys.executable} -m posedot estimate {DATA / 'broad_15_excerpt.csv'} -o - | head -1"
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=300)
    assert proc.stdout.startswith("t,valid,n,") and "Traceback" not in proc.stderr, proc.stderr


def test_version_is_the_package_metadata():
    proc = run("--version")
    assert proc.stdout.strip() == f"posedot {importlib.metadata.version('posedot')}" == f"posedot {posedot.__version__}"


def test_bench_core_without_scipy_says_what_to_install():
    code = "import sys; sys.modules['scipy'] = None; from posedot.cli import main; sys.exit(main(['bench', 'core', '--quick']))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "pip install 'posedot[bench]'" in proc.stderr and "Traceback" not in proc.stderr


def test_plot_of_an_empty_file_says_so(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    proc = run("plot", empty, "-o", tmp_path / "p.png", check=False)
    assert proc.returncode == 2 and proc.stderr.strip() != "posedot plot:" and "empty" in proc.stderr


def _compare_row(stdout: str, window: str):
    row = next(line for line in stdout.splitlines() if line.strip().startswith(window))
    return float(row.split()[2]), float(row.split("%")[0].split()[-1])  # RMS, coverage


def test_compare_finds_the_gyroscope_lag_and_reports_sigma_coverage():
    raw = run("compare", DATA / "broad_07_excerpt.csv", "--window", "0.02", "--t-offset", "0")
    rms_raw, coverage_raw = _compare_row(raw.stdout, "0.02")
    assert "shifted by +0.00 ms (as given" in raw.stdout and 1.0 < coverage_raw < 15.0  # far from white noise's 95 %
    assert "not the error against an IMU" in raw.stdout
    auto = run("compare", DATA / "broad_07_excerpt.csv", "--window", "0.02")
    offset = float(re.search(r"shifted by (\S+) ms \(estimated", auto.stdout).group(1))
    rms, coverage = _compare_row(auto.stdout, "0.02")
    assert -6.0 < offset < -2.5  # BROAD's gyroscope lags the mocap by about 4.3 ms
    assert rms < 0.5 * rms_raw and coverage > coverage_raw


def test_the_suggested_window_works_with_dropouts(tmp_path):
    t, p, q = spin_z(rate=100.0)
    src = tmp_path / "drop.csv"
    with open(src, "w") as fh:
        fh.write(",".join(HEADER) + "\n")
        for k in range(len(t)):
            pose = ["nan"] * 7 if k % 12 >= 10 else [repr(float(v)) for v in (*p[k], *q[k])]  # 10 poses, 2 dropouts
            fh.write(",".join([repr(float(t[k])), *pose]) + "\n")
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--window", "0.01", check=False)
    assert proc.returncode == 3 and "try --window" in proc.stderr
    suggested = re.search(r"try --window (\S+?)\. Nothing", proc.stderr).group(1)
    run("estimate", src, "-o", tmp_path / "o.csv", "--window", suggested)
    with open(src, "w") as fh:  # every other pose lost: no window can hold 3 samples, and it says so
        fh.write(",".join(HEADER) + "\n")
        for k in range(len(t)):
            pose = ["nan"] * 7 if k % 2 else [repr(float(v)) for v in (*p[k], *q[k])]
            fh.write(",".join([repr(float(t[k])), *pose]) + "\n")
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--window", "0.03", check=False)
    assert proc.returncode == 3 and "no window estimates most rows" in proc.stderr and "try --window" not in proc.stderr


def test_plot_reads_an_estimate_file_in_another_time_unit(tmp_path):
    pytest.importorskip("matplotlib")
    t, p, q = spin_z()
    src = tmp_path / "ms.csv"
    write_poses(src, [repr(float(v * 1e3)) for v in t], p, q)
    run("estimate", src, "-o", tmp_path / "e.csv", "--time-unit", "ms", "--window", "0.05")
    run("plot", tmp_path / "e.csv", "-o", tmp_path / "e.png")
