"""The posedot command line, run as a user would, on real files."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import posedot
import posedot.recordings
from posedot.synthetic import jittered_times, truth

DATA = Path(__file__).parent / "data"


def run(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "posedot", *map(str, args)], capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(proc.stderr)
    return proc


def read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def write_poses(path, t_text, p, q, header=("t", "px", "py", "pz", "qw", "qx", "qy", "qz"), extra=None):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(header) + (list(extra) if extra else []))
        for k in range(len(t_text)):
            w.writerow([t_text[k], *[repr(float(v)) for v in p[k]], *[repr(float(v)) for v in q[k]]] + (["x"] if extra else []))


def test_estimate_broad_excerpt(tmp_path):
    out = tmp_path / "out.csv"
    proc = run("estimate", DATA / "broad_15_excerpt.csv", "-o", out, "--window", "0.05", "--imu-lever-arm", "0.01,0.02,0.03")
    header, rows = read(out)
    src_header, src_rows = read(DATA / "broad_15_excerpt.csv")
    assert len(rows) == len(src_rows)
    assert [r[0] for r in rows] == [r[0] for r in src_rows]  # t exactly as given
    assert header[:3] == ["t", "valid", "n"] and header[-6:] == ["imu_accel_x", "imu_accel_y", "imu_accel_z", "imu_gyro_x", "imu_gyro_y", "imu_gyro_z"]
    assert "sigma_alpha_z" in header and "a_world_z" in header
    valid = np.array([int(r[1]) for r in rows])
    assert (valid == 0).sum() >= 17 and "17 dropouts" in proc.stderr
    # the CSV holds what the library computes
    tab_t = np.array([float(r[0]) for r in src_rows])
    col = header.index("omega_y")
    got = np.array([float(r[col]) for r in rows])
    tab = posedot.recordings.read_pose_csv(DATA / "broad_15_excerpt.csv")
    est = posedot.estimate(tab_t, np.nan_to_num(tab.p), np.where(tab.present[:, None], tab.q, [1, 0, 0, 0]), window=0.05, valid=tab.present)
    ok = est.valid
    np.testing.assert_allclose(got[ok], est.omega[ok, 1], rtol=1e-9, atol=1e-12)


def test_ns_times_xyzw_and_causal(tmp_path):
    t = jittered_times(400, 200.0, seed=31)
    tr = truth(t)
    t_ns = (1_700_000_000 * 10**9 + np.round(t * 1e9)).astype(np.int64)
    src = tmp_path / "in.csv"
    write_poses(src, [str(v) for v in t_ns], tr["p"], tr["q"][:, [1, 2, 3, 0]], header=("t_ns", "px", "py", "pz", "qx", "qy", "qz", "qw"), extra=["note"])
    out = tmp_path / "out.csv"
    # columns named wrongly (x, y, z, w values under qw, qx, qy, qz): --columns says which holds what
    src2 = tmp_path / "in2.csv"
    write_poses(src2, [str(v) for v in t_ns], tr["p"], tr["q"][:, [1, 2, 3, 0]], header=("t_ns", "px", "py", "pz", "qw", "qx", "qy", "qz"))
    run("estimate", src2, "-o", out, "--columns", "qx=qw,qy=qx,qz=qy,qw=qz", "--mode", "causal", "--window", "0.05")
    header, rows = read(out)
    assert header[0] == "t_ns" and [int(r[0]) for r in rows] == t_ns.tolist()
    est = posedot.estimate(t_ns, tr["p"], tr["q"], window=0.05, mode="causal")
    col = header.index("v_x")
    got = np.array([float(r[col]) for r in rows])
    np.testing.assert_allclose(got[est.valid], est.v[est.valid, 0], rtol=1e-9, atol=1e-12)
    # named columns in another order are found by name: the same numbers
    run("estimate", src, "-o", tmp_path / "o3.csv")
    header3, rows3 = read(tmp_path / "o3.csv")
    assert header3[0] == "t_ns" and [int(r[0]) for r in rows3] == t_ns.tolist()
    centred = posedot.estimate(t_ns, tr["p"], tr["q"])
    for name in ("v", "omega", "a", "alpha"):
        for k, axis in enumerate("xyz"):
            got3 = np.array([float(r[header3.index(f"{name}_{axis}")]) for r in rows3])
            np.testing.assert_allclose(got3, getattr(centred, name)[:, k], rtol=1e-9, atol=1e-12, err_msg=f"{name}_{axis}")


def test_malformed_row_stops_with_line_or_is_skipped(tmp_path):
    t = jittered_times(200, 100.0, seed=32)
    tr = truth(t)
    src = tmp_path / "in.csv"
    write_poses(src, [repr(float(v)) for v in t], tr["p"], tr["q"])
    lines = src.read_text().splitlines()
    lines[10] = lines[10].replace(lines[10].split(",")[3], "abc", 1)  # data row 10 is file line 11
    lines[50] = ",".join(lines[50].split(",")[:5])  # too few fields: line 51
    lines[80] = lines[80].split(",", 1)[0] + ",0,0,0,0,0,0,0"  # zero quaternion: line 81
    src.write_text("\n".join(lines) + "\n")
    proc = run("estimate", src, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2
    assert "line 11" in proc.stderr and "pz" in proc.stderr and "'abc' is not a number" in proc.stderr
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--on-error", "skip")
    assert "3 skipped" in proc.stderr and "line 51" in proc.stderr and "line 81" in proc.stderr
    header, rows = read(tmp_path / "o.csv")
    assert len(rows) == 200
    assert rows[9][1] == "0" and rows[49][1] == "0" and rows[79][1] == "0"
    assert sum(r[1] == "1" for r in rows) >= 190


def test_decreasing_time_names_the_line(tmp_path):
    t = jittered_times(50, 100.0, seed=33)
    t[20] = t[19] - 0.001
    tr = truth(t)
    src = tmp_path / "in.csv"
    write_poses(src, [repr(float(v)) for v in t], tr["p"], tr["q"])
    proc = run("estimate", src, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and "line 22" in proc.stderr and "does not increase" in proc.stderr


@pytest.mark.parametrize(
    "content, message",
    [("", "file is empty"), ("t,px,py,pz\n1,2,3,4\n", "header lacks column(s) qw, qx, qy, qz")],
)
def test_unreadable_files(tmp_path, content, message):
    src = tmp_path / "in.csv"
    src.write_text(content)
    proc = run("estimate", src, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and message in proc.stderr
    proc = run("estimate", tmp_path / "missing.csv", "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and "missing.csv" in proc.stderr


def test_bad_arguments():
    proc = run("estimate", "x.csv", "-o", "y.csv", "--window", "-1", check=False)
    assert proc.returncode == 2 and "positive number" in proc.stderr
    proc = run("estimate", "x.csv", "-o", "y.csv", "--imu-lever-arm", "1,2", check=False)
    assert proc.returncode == 2 and "3 comma-separated numbers" in proc.stderr


def test_compare_prints_gyroscope_rms():
    proc = run("compare", DATA / "broad_07_excerpt.csv", "--window", "0.02", "--t-offset", "0")  # as recorded
    line = [ln for ln in proc.stdout.splitlines() if ln.strip().startswith("0.02")][0]
    rms = float(line.split()[2])
    assert 0.3 < rms < 0.4


def test_bench_quick_runs():
    proc = run("bench", "core", "--quick", "--repeat", "1")
    assert "max/min" in proc.stdout and "savgol" in proc.stdout and "speed-up" in proc.stdout


def test_bench_slow_builds_slow_trials_from_a_rest_phase(tmp_path):
    """A file with 20 s of rest (white noise about a fixed pose) and a moving row: the slow trials come out, and the
    adaptive time scales beat the fixed ones on the slowest; a file with no rest phase is refused by name."""
    n = 5714  # 20 s at 285.7 Hz
    rng = np.random.default_rng(3)
    t = np.arange(n + 1) / 285.714
    p = np.array([0.1, -0.5, 1.2]) + 2e-4 * rng.standard_normal((n + 1, 3))
    q = posedot.quaternion.multiply(np.tile([0.9, 0.1, 0.3, 0.3] / np.linalg.norm([0.9, 0.1, 0.3, 0.3]), (n + 1, 1)),
                                    posedot.quaternion.from_rotvec(1e-3 * rng.standard_normal((n + 1, 3))))
    src = tmp_path / "rest.csv"
    with open(src, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "px", "py", "pz", "qw", "qx", "qy", "qz", "moving"])
        for k in range(n + 1):
            w.writerow([repr(float(t[k])), *map(repr, p[k].tolist()), *map(repr, q[k].tolist()), int(k == n)])
    out = run("bench", "slow", "--input", src).stdout
    lines = [ln for ln in out.splitlines() if ln.strip().startswith("speed")]
    assert len(lines) == 5, out
    slowest = lines[0]
    ratio = {k: float(slowest.split(f"; {k} ω ")[1].split("(")[1].split("x")[0]) for k in ("fixed", "adaptive")}
    assert ratio["adaptive"] < 0.5 * ratio["fixed"], slowest
    proc = run("bench", "slow", "--input", DATA / "broad_07_excerpt.csv", check=False)
    assert proc.returncode == 2 and "no rest phase" in proc.stderr, proc.stderr
    short = tmp_path / "short.csv"
    short.write_text("".join(src.read_text().splitlines(keepends=True)[:300]))  # 1 s of rest: no figure, a refusal
    proc = run("bench", "slow", "--input", short, check=False)
    assert proc.returncode == 2 and "longest rest phase" in proc.stderr and "under the 5 s" in proc.stderr, proc.stderr


def test_window_samples_on_the_command_line(tmp_path):
    t_ns = (1_700_000_000 * 10**9 + np.arange(300) * 5_000_000).astype(np.int64)  # 200 Hz, uniform
    tr = truth((t_ns - t_ns[0]) * 1e-9)
    src = tmp_path / "in.csv"
    write_poses(src, [str(v) for v in t_ns], tr["p"], tr["q"], header=("t_ns", "px", "py", "pz", "qw", "qx", "qy", "qz"))
    run("estimate", src, "-o", tmp_path / "o.csv", "--window-samples", "11")
    header, rows = read(tmp_path / "o.csv")
    est = posedot.estimate(t_ns, tr["p"], tr["q"], window_samples=11)
    assert [int(r[header.index("n")]) for r in rows] == est.n.tolist()
    got = np.array([float(r[header.index("a_x")]) for r in rows])
    np.testing.assert_allclose(got[est.valid], est.a[est.valid, 0], rtol=1e-9, atol=1e-12)
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--window-samples", "10", check=False)
    assert proc.returncode == 2 and "odd" in proc.stderr
    proc = run("estimate", src, "-o", tmp_path / "o.csv", "--window-samples", "11", "--window", "0.1", check=False)
    assert proc.returncode == 2 and "not allowed with argument" in proc.stderr


def test_the_smoother_on_the_command_line(tmp_path):
    out = tmp_path / "out.csv"
    run("estimate", DATA / "broad_15_excerpt.csv", "-o", out, "--method", "smoother", "--lag", "0.04", "--smoothing", "0.015,0.008")
    header, rows = read(out)
    tab = posedot.recordings.read_pose_csv(DATA / "broad_15_excerpt.csv")
    t = np.array([float(r[0]) for r in rows])
    est = posedot.estimate(t, np.nan_to_num(tab.p), np.where(tab.present[:, None], tab.q, [1, 0, 0, 0]), method="smoother",
                           lag=0.04, smoothing=(0.015, 0.008), valid=tab.present)
    got = np.array([float(r[header.index("omega_x")]) for r in rows])
    assert [int(r[1]) for r in rows] == est.valid.astype(int).tolist()
    np.testing.assert_allclose(got[est.valid], est.omega[est.valid, 0], rtol=1e-9, atol=1e-12)
    proc = run("compare", DATA / "broad_07_excerpt.csv", "--window", "0.02", "--method", "window,smoother")
    gyro = proc.stdout.split("specific force")[0]  # the gyroscope's rows; the accelerometer's follow, with the same labels
    rms = {ln.split()[0]: float(ln.split()[2]) for ln in gyro.splitlines() if ln.strip().startswith(("0.02", "smoother"))}
    assert rms["smoother"] < rms["0.02"]
    run("estimate", DATA / "broad_15_excerpt.csv", "-o", out, "--method", "smoother", "--smoothing", "adaptive")
    header, rows = read(out)
    est = posedot.estimate(t, np.nan_to_num(tab.p), np.where(tab.present[:, None], tab.q, [1, 0, 0, 0]), method="smoother",
                           smoothing="adaptive", valid=tab.present)
    got = np.array([float(r[header.index("omega_x")]) for r in rows])
    np.testing.assert_allclose(got[est.valid], est.omega[est.valid, 0], rtol=1e-9, atol=1e-12)
    for args, msg in ((("--lag", "0.05"), "apply to --method smoother"), (("--max-lag", "0.3"), "apply to --method smoother"),
                      (("--method", "smoother", "--lag", "0.1", "--max-lag", "0.05"), "max_lag must be a number of seconds >= lag"),
                      (("--method", "smoother", "--window", "0.1"), "not --window"),
                      (("--method", "smoother", "--smoothing", "0.01"), "2 comma-separated numbers"),
                      (("--method", "smoother", "--smoothing", "auto"), "(or adaptive)")):
        proc = run("estimate", DATA / "broad_15_excerpt.csv", "-o", tmp_path / "x.csv", *args, check=False)
        assert proc.returncode == 2 and msg in proc.stderr, proc.stderr
