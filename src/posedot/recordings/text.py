"""Text recordings: posedot CSV, TUM trajectories, EuRoC/ASL CSV."""

from __future__ import annotations

import csv

from .fastcsv import read_fast
from .table import POSE_COLUMNS, CsvError, PoseTable, Spec, is_float, open_text, parse_rows


def read_pose_csv(path, quat_order: str | None = None, on_error: str = "raise", extra_columns=(), columns=None) -> PoseTable:
    """Read a CSV with a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz.

    Other columns are ignored. A row whose pose fields are empty or NaN is a
    dropout. A malformed row (unparsable, wrong field count, non-increasing
    time, infinite values, a zero or far-from-unit quaternion) raises
    CsvError naming its line, or with on_error="skip" is skipped and listed.
    columns maps posedot's names onto the file's ({"t": "Time", "px": "X", ...}).
    The quaternion columns are read by their names, so quat_order can only
    agree with them ("wxyz"); "xyzw" contradicts them and raises CsvError.
    """
    rename = column_map(columns)
    with open_text(path) as (fh, bar):
        reader = csv.reader(fh)
        try:
            written = [h.strip() for h in next(reader)]
        except StopIteration:
            raise CsvError(path, "file is empty; expected a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz") from None
        header = _renamed(path, written, rename)
        time_column = "t_ns" if "t_ns" in header and "t" not in header else "t"
        missing = [c for c in (time_column, *POSE_COLUMNS, *extra_columns) if c not in header]
        if missing:
            hint = "" if rename else "; map a vendor's names onto these with --columns (e.g. t=Time,px=X)"
            raise CsvError(path, f"header lacks column(s) {', '.join(missing)}; it has {', '.join(written)}{hint}", line=1)
        if quat_order not in (None, "wxyz"):
            names = ", ".join(written[header.index(c)] for c in POSE_COLUMNS[3:])
            raise CsvError(path, f"the header names the quaternion columns ({names}), so they are read by name; quat_order "
                           f"{quat_order!r} (--quat-order) contradicts the names: leave it out, it is for positional formats "
                           "such as TUM (or, if the names are wrong, rename them with --columns)", line=1)
        spec = Spec(
            time_column=time_column,
            time_index=header.index(time_column),
            pose_index=[header.index(c) for c in POSE_COLUMNS],
            pose_names=[written[header.index(c)] for c in POSE_COLUMNS],
            extra_index=[header.index(c) for c in extra_columns],
            extra_names=list(extra_columns),
            width=len(header),
        )
        fast = read_fast(path, spec, on_error)
        if fast is not None:
            return fast
        rows = ((reader.line_num, row) for row in reader)
        return parse_rows(path, rows, spec, bar, on_error)


COLUMN_NAMES = ("t", "t_ns", *POSE_COLUMNS)


def column_map(columns) -> dict:
    """{posedot name: file's name} from a dict or from text "t=Time,px=X,..."; ValueError names a bad entry."""
    if not columns:
        return {}
    if isinstance(columns, str):
        pairs = [part.split("=", 1) for part in columns.split(",") if part.strip()]
        bad = [p[0] for p in pairs if len(p) != 2 or not p[1].strip()]
        if bad:
            raise ValueError(f"columns: {bad[0]!r} is not NAME=FILE_COLUMN (e.g. t=Time,px=X)")
        columns = {a.strip(): b.strip() for a, b in pairs}
    unknown = [k for k in columns if k not in COLUMN_NAMES]
    if unknown:
        raise ValueError(f"columns: {unknown[0]!r} is not one of posedot's names: {', '.join(COLUMN_NAMES)}")
    return dict(columns)


def _renamed(path, header: list[str], rename: dict) -> list[str]:
    """The header in posedot's names: each mapped file column takes its posedot name."""
    missing = [theirs for theirs in rename.values() if theirs not in header]
    if missing:
        raise CsvError(path, f"--columns names {', '.join(map(repr, missing))}, not in the header: {', '.join(header)}", line=1)
    ours = {theirs: mine for mine, theirs in rename.items()}
    taken = {mine for mine in rename}
    return [ours.get(h, "" if h in taken else h) for h in header]  # a mapped name no longer means its old column


TUM_ORDERS = {"xyzw": [1, 2, 3, 7, 4, 5, 6], "wxyz": [1, 2, 3, 4, 5, 6, 7]}  # fields of px..qz in `t tx ty tz q q q q`


def read_tum(path, on_error: str = "raise", quat_order: str | None = None) -> PoseTable:
    """A TUM trajectory: `t tx ty tz qx qy qz qw` per line, whitespace-separated, '#' comments.

    The fields are positional: quat_order says their order if not TUM's own xyzw.
    """
    order = quat_order or "xyzw"
    if order not in TUM_ORDERS:
        raise ValueError(f"quat_order must be 'wxyz' or 'xyzw', not {order!r}")
    spec = Spec("t", 0, TUM_ORDERS[order], ["tx", "ty", "tz", "qw", "qx", "qy", "qz"], [], [], 8)
    with open_text(path) as (fh, bar):
        rows = ((k, line.split()) for k, line in enumerate(fh, start=1) if line.strip() and not line.lstrip().startswith("#"))
        return parse_rows(path, rows, spec, bar, on_error)


def read_euroc(path, on_error: str = "raise") -> PoseTable:
    """EuRoC/ASL `vicon0/data.csv` or ground truth: `#timestamp [ns], p_RS_R_x [m], ..., q_RS_w [], ...` (wxyz)."""
    with open_text(path) as (fh, bar):
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        names = [h.split(" [")[0].lstrip("#").strip() for h in header]
        want = ["timestamp", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z"]
        missing = [c for c in want if c not in names]
        if missing:
            raise CsvError(path, f"not an EuRoC pose file: header lacks {', '.join(missing)}", line=1)
        spec = Spec(
            "t_ns", names.index("timestamp"), [names.index(c) for c in want[1:]], want[1:], [], [], len(header)
        )
        rows = ((reader.line_num, row) for row in reader)
        return parse_rows(path, rows, spec, bar, on_error)


FORMATS = {"csv": read_pose_csv, "tum": read_tum, "euroc": read_euroc}


def detect_format(path) -> str:
    """'csv', 'tum' or 'euroc', from the file's first meaningful line; CsvError when none fits."""
    try:
        with open(path) as fh:
            first = ""
            for line in fh:
                if line.strip():
                    first = line.strip()
                    if not (first.startswith("#") and not first.lower().startswith("#timestamp")):
                        break
    except OSError as exc:
        raise CsvError(path, exc.strerror or str(exc)) from None
    except UnicodeDecodeError:
        first = ""
    if not first:
        raise CsvError(path, "file is empty; expected a posedot CSV, a TUM trajectory or an EuRoC CSV")
    head = [h.strip() for h in first.split(",")]
    if first.lower().startswith("#timestamp") or "p_RS_R_x" in first:
        return "euroc"
    if (("t" in head or "t_ns" in head) and "px" in head) or (len(head) > 1 and not all(is_float(h) for h in head)):
        return "csv"  # a comma-separated header: posedot's names, or a vendor's for --columns to map
    fields = first.split()
    if len(fields) == 8 and all(is_float(f) for f in fields):
        return "tum"
    raise CsvError(
        path,
        "cannot tell the format: expected a posedot CSV (header t or t_ns, px, py, pz, qw, qx, qy, qz), "
        "a TUM trajectory (t tx ty tz qx qy qz qw per line) or an EuRoC CSV (#timestamp [ns], p_RS_R_x [m], ...); "
        "say which with --format",
        line=1,
    )
