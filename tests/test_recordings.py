"""Recorded data: TUM and EuRoC files, told apart from posedot CSV, estimated like it."""

import numpy as np
import pytest

import posedot
from posedot.recordings import CsvError, detect_format, read_pose_csv, read_poses
from posedot.synthetic import jittered_times, truth

from test_cli import DATA, read, run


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


def _tables_equal(a, b) -> bool:
    return (a.t_text == b.t_text and a.time_column == b.time_column and np.array_equal(a.t, b.t)
            and all(np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True) for k in ("p", "q", "present", "skipped"))
            and a.extra.keys() == b.extra.keys() and all(np.array_equal(a.extra[k], b.extra[k], equal_nan=True) for k in a.extra))


def test_the_fast_csv_path_reads_what_the_line_by_line_reader_reads(tmp_path, monkeypatch):
    """The compiled pass where it can, the line-numbered reader where it cannot: the same table either way."""
    import posedot.recordings.text as text
    from posedot.recordings import fastcsv

    ns = tmp_path / "ns.csv"
    ns.write_bytes(b"t_ns,px,py,pz,qw,qx,qy,qz,g\r\n" + b"".join(
        b"%d,0.%d,1,2,1,0,0,0,%d\r\n" % (1_700_000_000_123_456_789 + 5_000_000 * k, k, k) for k in range(50)))
    dropout = tmp_path / "dropout.csv"
    dropout.write_text("t,px,py,pz,qw,qx,qy,qz\n0.0,0,0,0,1,0,0,0\n0.01,nan,nan,nan,nan,nan,nan,nan\n0.02,1,0,0,1,0,0,0\n")
    empty_field = tmp_path / "empty.csv"
    empty_field.write_text("t,px,py,pz,qw,qx,qy,qz\n0.0,0,0,0,1,0,0,0\n0.01,,,,,,,\n0.02,1,0,0,1,0,0,0\n")
    cases = [(DATA / "broad_07_excerpt.csv", ("gx", "gy", "gz")), (DATA / "broad_15_excerpt.csv", ()), (ns, ("g",)), (dropout, ()), (empty_field, ())]
    taken = []
    real = fastcsv.read_fast
    monkeypatch.setattr(text, "read_fast", lambda *a: taken.append(real(*a)) or taken[-1])
    fast = [read_pose_csv(path, extra_columns=extra) for path, extra in cases]
    assert [t is not None for t in taken] == [True, True, True, True, True]  # an empty field is missing, as nan is
    monkeypatch.setattr(text, "read_fast", lambda *a: None)
    for (path, extra), got in zip(cases, fast):
        assert _tables_equal(got, read_pose_csv(path, extra_columns=extra)), path
    assert fast[2].t.dtype == np.int64 and fast[2].t[0] == 1_700_000_000_123_456_789  # int ns exactly


def test_a_bad_row_is_still_named_by_its_line_after_the_fast_path_declines(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,px,py,pz,qw,qx,qy,qz\n0.0,0,0,0,1,0,0,0\n0.01,0,abc,0,1,0,0,0\n")
    with pytest.raises(CsvError, match="line 3: column py: 'abc' is not a number"):
        read_pose_csv(bad)
    inf = tmp_path / "inf.csv"
    inf.write_text("t,px,py,pz,qw,qx,qy,qz\n0.0,0,0,0,1,0,0,0\n0.01,0,inf,0,1,0,0,0\n")
    with pytest.raises(CsvError, match="line 3"):
        read_pose_csv(inf)
    back = tmp_path / "back.csv"
    back.write_text("t,px,py,pz,qw,qx,qy,qz\n0.0,0,0,0,1,0,0,0\n0.02,0,0,0,1,0,0,0\n0.01,0,0,0,1,0,0,0\n")
    with pytest.raises(CsvError, match="line 4: t 0.01 does not increase on line 3"):
        read_pose_csv(back)


def test_the_compiled_formatter_writes_what_printf_writes():
    """Ten significant digits as %.10g: the same text, or (at a rounding tie) one unit off in the tenth digit."""
    from posedot.recordings.fastformat import format_rows

    rng = np.random.default_rng(7)
    vals = np.concatenate([rng.standard_normal((3000, 4)) * 10.0 ** rng.integers(-320, 308, (3000, 4)),
                           rng.standard_normal((3000, 4)) * 10.0 ** rng.integers(-6, 12, (3000, 4))])
    vals[:3] = [[np.nan, np.inf, -np.inf, -0.0], [0.0, 1e10, 9999999999.5, 1e-4], [1.7976931348623157e308, 5e-324, 0.1, 123456789012.0]]
    ints = rng.integers(-5, 10**6, (len(vals), 2))
    lead = [f"{k * 0.001:.6f}" for k in range(len(vals))]
    lines = format_rows(lead, ints, vals).decode().splitlines()
    assert len(lines) == len(vals)
    same = 0
    for k, line in enumerate(lines):
        fields = line.split(",")
        assert fields[0] == lead[k] and [int(x) for x in fields[1:3]] == ints[k].tolist()
        for text, v in zip(fields[3:], vals[k]):
            ref = "%.10g" % v
            same += text == ref
            if text != ref:
                assert ("e" in text) == ("e" in ref) and abs(float(text) - v) <= 1.5e-10 * abs(v), (text, ref)
    assert same >= 0.999 * vals.size


def test_the_fast_path_leaves_nan_times_and_comment_marks_to_the_line_by_line_reader(tmp_path):
    nan_time = tmp_path / "nan.csv"
    nan_time.write_text("t,px,py,pz,qw,qx,qy,qz\nnan,0,0,0,1,0,0,0\n" + "".join(f"0.0{k},0,0,0,1,0,0,0\n" for k in range(1, 6)))
    with pytest.raises(CsvError, match="line 2: t 'nan' is not a finite number of seconds"):
        read_pose_csv(nan_time)
    tab = read_pose_csv(nan_time, on_error="skip")
    assert tab.skipped.tolist() == [True, False, False, False, False, False]
    hashed = tmp_path / "hash.csv"
    hashed.write_text("px,py,pz,qw,qx,qy,qz,t\n0,0,0,1,0,0,0,0.01#c\n0,0,0,1,0,0,0,0.02\n")
    with pytest.raises(CsvError, match="line 2"):
        read_pose_csv(hashed)
    with pytest.raises(ValueError, match="on_error"):
        read_pose_csv(DATA / "broad_15_excerpt.csv", on_error="bogus")


def test_a_time_text_with_a_line_break_still_gives_one_line_per_row():
    from posedot.recordings.fastformat import format_rows

    lines = format_rows(["1.0", "2.\n0", "3.0"], np.zeros((3, 1), np.int64), np.ones((3, 2))).decode().splitlines()
    assert lines == ["1.0,0,1,1", "2. 0,0,1,1", "3.0,0,1,1"]
