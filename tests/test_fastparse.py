"""The compiled CSV pass reads what the line-numbered reader reads, bit for bit, or hands the file over to it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import posedot.recordings.text as text
from posedot.recordings import CsvError, fastcsv, read_pose_csv

HEADER = "t,px,py,pz,qw,qx,qy,qz,g"

# spellings float() takes, each of which the pass must read to the same double
number = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),  # 17 digits: strtod's part
    st.floats(-1e6, 1e6).map(lambda v: f"{v:.6f}"),  # short: the exact fast path
    st.floats(allow_nan=False, allow_infinity=False).map(lambda v: f"{v:.3E}").filter(lambda s: math.isfinite(float(s))),
    st.integers(-10**25, 10**25).map(str),  # more digits than 19
    st.sampled_from(["0", "-0", "+1.5", " 2 ", "\t3\t", "1.", ".5", "-.5e-3", "1e22", "1e23", "9007199254740993",
                     "0.1", "4.9e-324", "2.2250738585072011e-308", "1.7976931348623157e308", "00012.50", "1e-400"]),
)
missing = st.sampled_from(["", "nan", "NaN", "-nan", "+NAN", " nan "])
handed_over = st.sampled_from(["1_0", "inf", "1e400", "0x10", "abc", "1.5e", "--1", '"1"', "1 2"])


def _tables_equal(a, b) -> bool:
    return (a.t_text == b.t_text and a.time_column == b.time_column and np.array_equal(a.t, b.t) and a.problems == b.problems
            and all(np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True) for k in ("p", "q", "present", "skipped"))
            and a.extra.keys() == b.extra.keys() and all(np.array_equal(a.extra[k], b.extra[k], equal_nan=True) for k in a.extra))


def _both(path, monkeypatch, **kw):
    """(table by the pass or None if it handed over, table by the line-numbered reader)."""
    taken = []
    real = fastcsv.read_fast
    monkeypatch.setattr(text, "read_fast", lambda *a: taken.append(real(*a)) or taken[-1])
    fast = read_pose_csv(path, **kw)
    monkeypatch.setattr(text, "read_fast", lambda *a: None)
    slow = read_pose_csv(path, **kw)
    monkeypatch.setattr(text, "read_fast", real)
    assert _tables_equal(fast, slow), path
    return taken[0], slow


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.tuples(st.lists(st.one_of(number, missing), min_size=7, max_size=7), st.one_of(number, missing)),
                     min_size=1, max_size=30),
       crlf=st.booleans(), blank=st.booleans())
def test_every_spelling_of_a_number_reads_to_the_same_double(tmp_path_factory, monkeypatch, rows, crlf, blank):
    path = tmp_path_factory.mktemp("csv") / "poses.csv"
    end = "\r\n" if crlf else "\n"
    lines = [HEADER] + [",".join([f"{0.01 * k:.2f}", *pose, g]) for k, (pose, g) in enumerate(rows)]
    if blank:
        lines.insert(2, "")  # csv skips a blank line, and so must the line numbers
    path.write_bytes((end.join(lines) + end).encode())
    fast, _ = _both(path, monkeypatch, extra_columns=("g",), on_error="skip")
    assert fast is not None, "a file of numbers float() reads must not be handed over"


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad=handed_over, column=st.integers(0, 8), at=st.integers(0, 4))
def test_what_float_reads_differently_or_not_at_all_is_handed_over(tmp_path_factory, monkeypatch, bad, column, at):
    path = tmp_path_factory.mktemp("csv") / "poses.csv"
    rows = [[f"{0.01 * k:.2f}", "0", "0", "0", "1", "0", "0", "0", "7"] for k in range(5)]
    rows[at][column] = bad
    path.write_text("\n".join([HEADER] + [",".join(r) for r in rows]) + "\n")
    try:
        fast, _ = _both(path, monkeypatch, extra_columns=("g",), on_error="skip")
    except Exception as exc:  # the line-numbered reader's own verdict, e.g. a quoted field's line
        assert "line" in str(exc)
        return
    assert fast is None


@pytest.mark.parametrize("ns", [False, True])
def test_a_file_split_in_two_halves_keeps_its_rows_and_line_numbers(tmp_path, monkeypatch, ns):
    """Over 1 MB the halves are parsed on two threads: blank lines and bad rows on either side keep their line numbers."""
    n = 40_000
    t = [str(1_700_000_000_000_000_000 + 1_000_000 * k) if ns else f"{1.7e9 + 0.001 * k:.3f}" for k in range(n)]
    lines = [("t_ns" if ns else "t") + ",px,py,pz,qw,qx,qy,qz"]
    lines += [f"{t[k]},{0.001 * k:.4f},1,2,1,0,0,0" if k % 9973 else f"{t[k]},0,0,0,0,0,0,0" for k in range(n)]  # zero quaternions
    lines[10_000:10_000] = [""]
    lines[35_000:35_000] = ["", ""]
    path = tmp_path / "big.csv"
    path.write_text("\n".join(lines))  # no newline at the end
    assert path.stat().st_size > 1 << 20
    fast, slow = _both(path, monkeypatch, on_error="skip")
    assert fast is not None and len(slow.problems) == 5 and "line 2:" in slow.problems[0]
    assert slow.t.dtype == (np.int64 if ns else np.float64)


def test_an_int64_time_at_its_bounds_and_one_past(tmp_path, monkeypatch):
    path = tmp_path / "ns.csv"
    path.write_text("t_ns,px,py,pz,qw,qx,qy,qz\n-9223372036854775808,0,0,0,1,0,0,0\n9223372036854775807,0,0,0,1,0,0,0\n")
    fast, slow = _both(path, monkeypatch)
    assert fast is not None and slow.t.tolist() == [-2**63, 2**63 - 1]
    path.write_text("t_ns,px,py,pz,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n9223372036854775808,0,0,0,1,0,0,0\n")
    with pytest.raises(CsvError, match=r"line 3: t_ns '9223372036854775808' is not an integer number of nanoseconds \(within int64\)"):
        read_pose_csv(path)
