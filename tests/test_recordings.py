"""Recorded data: TUM and EuRoC files, told apart from posedot CSV, estimated like it."""

import numpy as np
import pytest

import posedot
from posedot.recordings import CsvError, detect_format, read_poses
from posedot.synthetic import jittered_times, truth

from test_cli import read, run


def _motion(n=300, seed=41):
    t = 1_400_000_000.0 + jittered_times(n, 200.0, seed=seed)
    tr = truth(t - t[0])
    return t, tr["p"], tr["q"]


def write_tum(path, t, p, q):
    with open(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for i in range(len(t)):
            fh.write(" ".join(repr(float(v)) for v in (t[i], *p[i], q[i, 1], q[i, 2], q[i, 3], q[i, 0])) + "\n")


def write_euroc(path, t_ns, p, q, ground_truth=False):
    head = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"
    if ground_truth:
        head += ",v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1]"
    with open(path, "w") as fh:
        fh.write(head + "\n")
        for i in range(len(t_ns)):
            vals = [*p[i], *q[i]] + ([0.0, 0.0, 0.0] if ground_truth else [])
            fh.write(",".join([str(int(t_ns[i]))] + [repr(float(v)) for v in vals]) + "\n")


def test_tum_is_detected_and_read(tmp_path):
    t, p, q = _motion()
    path = tmp_path / "traj.txt"
    write_tum(path, t, p, q)
    assert detect_format(path) == "tum"
    tab = read_poses(path)
    assert tab.time_column == "t" and np.array_equal(tab.t, t)
    np.testing.assert_allclose(tab.q, q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-15)
    out = tmp_path / "out.csv"
    run("estimate", path, "-o", out, "--window", "0.05")
    header, rows = read(out)
    ref = posedot.estimate(t, p, q, window=0.05)
    got = np.array([float(r[header.index("omega_z")]) for r in rows])
    np.testing.assert_allclose(got[ref.valid], ref.omega[ref.valid, 2], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("ground_truth", [False, True])
def test_euroc_is_detected_and_read(tmp_path, ground_truth):
    t, p, q = _motion(seed=42)
    t_ns = np.round(t * 1e9).astype(np.int64)
    path = tmp_path / "data.csv"
    write_euroc(path, t_ns, p, q, ground_truth)
    assert detect_format(path) == "euroc"
    out = tmp_path / "out.csv"
    run("estimate", path, "-o", out)
    header, rows = read(out)
    assert header[0] == "t_ns" and [int(r[0]) for r in rows] == t_ns.tolist()
    ref = posedot.estimate(t_ns, p, q)
    got = np.array([float(r[header.index("v_x")]) for r in rows])
    np.testing.assert_allclose(got[ref.valid], ref.v[ref.valid, 0], rtol=1e-9, atol=1e-12)


def test_broken_recordings_name_the_format_and_line(tmp_path):
    t, p, q = _motion(n=20)
    path = tmp_path / "traj.txt"
    write_tum(path, t, p, q)
    lines = path.read_text().splitlines()
    lines[5] = lines[5].rsplit(" ", 1)[0]  # 7 fields: file line 6
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CsvError, match="line 6: expected 8 fields, found 7"):
        read_poses(path)
    proc = run("estimate", path, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and "line 6" in proc.stderr
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x00\x01garbage\n1 2 3\n")
    proc = run("estimate", junk, "-o", tmp_path / "o.csv", check=False)
    assert proc.returncode == 2 and "cannot tell the format" in proc.stderr and "--format" in proc.stderr
    # told the wrong format, it says what it expected
    proc = run("estimate", path, "-o", tmp_path / "o.csv", "--format", "euroc", check=False)
    assert proc.returncode == 2 and "not an EuRoC pose file" in proc.stderr
