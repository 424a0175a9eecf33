"""CSV pose files in, CSV estimates out."""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .batch import Estimates
from .imu import ImuReading
from .validation import pose_problems, problem_message, to_wxyz

POSE_COLUMNS = ("px", "py", "pz", "qw", "qx", "qy", "qz")
_MISSING = {"", "nan", "-nan", "+nan"}


class CsvError(ValueError):
    """A CSV file posedot cannot read; names the file and the line."""

    def __init__(self, path, message: str, line: int | None = None):
        self.path, self.line = str(path), line
        super().__init__(f"{path}" + (f", line {line}" if line else "") + f": {message}")


@dataclass
class PoseTable:
    """The rows of a pose file. Rows that are dropouts or were skipped carry no pose."""

    time_column: str  # "t" (float seconds) or "t_ns" (integer nanoseconds)
    t_text: list[str]  # the time field of every row, as written
    t: np.ndarray  # parsed times (float64 or int64); undefined where skipped
    p: np.ndarray  # (n, 3)
    q: np.ndarray  # (n, 4) wxyz
    present: np.ndarray  # bool: the row carries a usable pose
    skipped: np.ndarray  # bool: malformed or invalid row skipped under on_error="skip"
    problems: list[str]  # one message per skipped row
    extra: dict[str, np.ndarray]  # the extra_columns asked for, as floats (NaN where empty)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="B", unit_scale=True, disable=not sys.stderr.isatty(), leave=False)


def read_pose_csv(path, quat_order: str = "wxyz", on_error: str = "raise", extra_columns=()) -> PoseTable:
    """Read a CSV with a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz.

    Other columns are ignored. A row whose pose fields are empty or NaN is a
    dropout. A malformed row (unparsable, wrong field count, non-increasing
    time, infinite values, a zero or far-from-unit quaternion) raises
    CsvError naming its line, or with on_error="skip" is skipped and listed.
    The quaternion columns keep their names; quat_order="xyzw" says the file
    stores them in that order.
    """
    with _open(path) as (fh, bar):
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise CsvError(path, "file is empty; expected a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz") from None
        time_column = "t_ns" if "t_ns" in header and "t" not in header else "t"
        missing = [c for c in (time_column, *POSE_COLUMNS, *extra_columns) if c not in header]
        if missing:
            raise CsvError(path, f"header lacks column(s) {', '.join(missing)}; it has {', '.join(header)}", line=1)
        spec = _Spec(
            time_column=time_column,
            time_index=header.index(time_column),
            pose_index=[header.index(c) for c in POSE_COLUMNS],
            pose_names=list(POSE_COLUMNS),
            extra_index=[header.index(c) for c in extra_columns],
            extra_names=list(extra_columns),
            width=len(header),
        )
        rows = ((reader.line_num, row) for row in reader)
        return _parse(path, rows, spec, bar, quat_order, on_error)


def read_tum(path, on_error: str = "raise") -> PoseTable:
    """A TUM trajectory: `t tx ty tz qx qy qz qw` per line, whitespace-separated, '#' comments."""
    spec = _Spec("t", 0, [1, 2, 3, 7, 4, 5, 6], ["tx", "ty", "tz", "qw", "qx", "qy", "qz"], [], [], 8)
    with _open(path) as (fh, bar):
        rows = ((k, line.split()) for k, line in enumerate(fh, start=1) if line.strip() and not line.lstrip().startswith("#"))
        return _parse(path, rows, spec, bar, "wxyz", on_error)


def read_euroc(path, on_error: str = "raise") -> PoseTable:
    """EuRoC/ASL `vicon0/data.csv` or ground truth: `#timestamp [ns], p_RS_R_x [m], ..., q_RS_w [], ...` (wxyz)."""
    with _open(path) as (fh, bar):
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        names = [h.split(" [")[0].lstrip("#").strip() for h in header]
        want = ["timestamp", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z"]
        missing = [c for c in want if c not in names]
        if missing:
            raise CsvError(path, f"not an EuRoC pose file: header lacks {', '.join(missing)}", line=1)
        spec = _Spec(
            "t_ns", names.index("timestamp"), [names.index(c) for c in want[1:]], want[1:], [], [], len(header)
        )
        rows = ((reader.line_num, row) for row in reader)
        return _parse(path, rows, spec, bar, "wxyz", on_error)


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
    if ("t" in head or "t_ns" in head) and "px" in head:
        return "csv"
    fields = first.split()
    if len(fields) == 8 and all(_is_float(f) for f in fields):
        return "tum"
    raise CsvError(
        path,
        "cannot tell the format: expected a posedot CSV (header t or t_ns, px, py, pz, qw, qx, qy, qz), "
        "a TUM trajectory (t tx ty tz qx qy qz qw per line) or an EuRoC CSV (#timestamp [ns], p_RS_R_x [m], ...); "
        "say which with --format",
        line=1,
    )


def read_poses(
    path, format: str | None = None, quat_order: str = "wxyz", on_error: str = "raise", extra_columns=(), topic=None, frame=None
) -> PoseTable:
    """Read a recording in any supported format (detected from the file unless format says).

    Bags (ROS 1 .bag, ROS 2 directory) need topic, and frame for a tf topic.
    """
    from .bags import is_bag, read_bag

    if format == "bag" or (format is None and is_bag(path)):
        return read_bag(path, topic, frame)
    fmt = format or detect_format(path)
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    if fmt == "csv":
        return read_pose_csv(path, quat_order=quat_order, on_error=on_error, extra_columns=extra_columns)
    if extra_columns:
        raise ValueError(f"extra columns are only read from posedot CSV files, not {fmt}")
    return FORMATS[fmt](path, on_error=on_error)


@dataclass
class _Spec:
    time_column: str  # "t" (float s) or "t_ns" (int ns), also the output's time column
    time_index: int
    pose_index: list[int]  # px py pz qw qx qy qz, in the file's fields
    pose_names: list[str]  # the file's names for them, for messages
    extra_index: list[int]
    extra_names: list[str]
    width: int


class _open:
    """Open a file for reading with a progress bar on a terminal; CsvError if it cannot be opened."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self):
        try:
            self.fh = open(self.path, newline="")
        except OSError as exc:
            raise CsvError(self.path, exc.strerror or str(exc)) from None
        self.bar = _progress(self.path.stat().st_size, self.path.name)
        return self.fh, self.bar

    def __exit__(self, *exc):
        self.bar.close()
        self.fh.close()
        return False


def _parse(path, rows, spec: _Spec, bar, quat_order: str, on_error: str) -> PoseTable:
    """Rows (line number, fields) of any format -> PoseTable, with the checks of read_pose_csv."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    ns = spec.time_column == "t_ns"
    ti, cols, width = spec.time_index, spec.pose_index, spec.width
    t_text: list[str] = []
    t_vals: list = []
    poses: list[list[float]] = []
    present: list[bool] = []
    extra_vals: list[list[float]] = []
    bad: dict[int, str] = {}
    lines: list[int] = []
    read = 0
    for line, row in rows:
        k = len(t_text)
        read += sum(map(len, row)) + len(row)
        if k % 8192 == 0:
            bar.update(read)
            read = 0
        if not row:  # blank line
            continue
        lines.append(line)
        t_text.append(row[ti].strip() if ti < len(row) else "")
        t_vals.append(0 if ns else math.nan)
        poses.append([math.nan] * 7)
        present.append(False)
        if len(row) != width:
            bad[k] = f"line {line}: expected {width} fields, found {len(row)}"
            extra_vals.append([math.nan] * len(spec.extra_index))
            continue
        extra_vals.append([_float_or_nan(row[c]) for c in spec.extra_index])
        try:
            t_vals[k] = int(t_text[k]) if ns else float(t_text[k])
            if not ns and not math.isfinite(t_vals[k]):
                raise ValueError
        except ValueError:
            kind = "an integer number of nanoseconds" if ns else "a finite number of seconds"
            bad[k] = f"line {line}: {spec.time_column} {t_text[k]!r} is not {kind}"
            continue
        fields = [row[c].strip() for c in cols]
        if any(f.lower() in _MISSING for f in fields):
            continue  # dropout: tracking lost
        try:
            poses[k] = [float(f) for f in fields]
            present[k] = True
        except ValueError:
            name, text = next((n, f) for n, f in zip(spec.pose_names, fields) if not _is_float(f))
            bad[k] = f"line {line}: column {name}: {text!r} is not a number"
    return _finish(path, spec, t_text, t_vals, poses, present, extra_vals, bad, lines, quat_order, on_error)


def _finish(path, spec, t_text, t_vals, poses, present, extra_vals, bad, lines, quat_order, on_error) -> PoseTable:
    ns = spec.time_column == "t_ns"
    time_column = spec.time_column
    n = len(t_text)
    t = np.array(t_vals, dtype=np.int64 if ns else np.float64)
    x = np.array(poses, dtype=np.float64).reshape(n, 7)
    p, q = x[:, :3], to_wxyz(x[:, 3:], quat_order)
    present_a = np.array(present, dtype=bool)
    reason, norm = pose_problems(p, q, present_a)
    for k in np.flatnonzero(reason != ""):
        bad.setdefault(int(k), f"line {lines[k]}: " + problem_message(str(reason[k]), p[k], q[k], norm[k]))
    # times must increase over the rows kept; a skipped row does not count
    last = None
    for k in range(n):
        if k in bad:
            continue
        if last is not None and not t[k] > t[last]:
            bad[k] = f"line {lines[k]}: {time_column} {t_text[k]} does not increase on line {lines[last]} ({t_text[last]})"
            continue
        last = k
    if bad and on_error == "raise":
        k = min(bad)
        raise CsvError(path, bad[k].split(": ", 1)[1], line=lines[k])
    skipped = np.zeros(n, dtype=bool)
    skipped[list(bad)] = True
    present_a &= ~skipped
    q = np.where(present_a[:, None], q / norm[:, None], np.nan)
    ex = np.array(extra_vals, dtype=np.float64).reshape(n, len(spec.extra_index))
    extra = {c: ex[:, k] for k, c in enumerate(spec.extra_names)}
    return PoseTable(time_column, t_text, t, p, q, present_a, skipped, [bad[k] for k in sorted(bad)], extra)


def _float_or_nan(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def output_columns(time_column: str, with_imu: bool) -> list[str]:
    cols = [time_column, "valid", "n"]
    for name in ("v", "omega", "a", "alpha", "v_world", "a_world"):
        cols += [f"{name}_{c}" for c in "xyz"]
    for name in ("v", "omega", "a", "alpha"):
        cols += [f"sigma_{name}_{c}" for c in "xyz"]
    if with_imu:
        cols += [f"imu_accel_{c}" for c in "xyz"] + [f"imu_gyro_{c}" for c in "xyz"]
    return cols


def write_estimates_csv(path, table: PoseTable, est: Estimates, imu: ImuReading | None = None) -> None:
    """One row per input row: time as written, valid, n, the estimates, sigma, and the IMU if given."""
    blocks = [est.valid[:, None].astype(float), est.n[:, None].astype(float)]
    blocks += [getattr(est, k) for k in ("v", "omega", "a", "alpha", "v_world", "a_world")]
    blocks += [getattr(est, "sigma_" + k) for k in ("v", "omega", "a", "alpha")]
    if imu is not None:
        blocks += [imu.accel, imu.gyro]
    values = np.concatenate(blocks, axis=1)
    fmt = ["%d", "%d"] + ["%.10g"] * (values.shape[1] - 2)
    header = ",".join(output_columns(table.time_column, imu is not None))
    chunk = 20000
    with open(path, "w", newline="") as fh, _progress(len(values), Path(path).name) as bar:
        bar.unit, bar.unit_scale = "row", False
        fh.write(header + "\n")
        for a in range(0, len(values), chunk):
            rows = values[a : a + chunk]
            lines = [",".join((tt, *(f % v for f, v in zip(fmt, r)))) for tt, r in zip(table.t_text[a : a + chunk], rows.tolist())]
            fh.write("\n".join(lines) + "\n")
            bar.update(len(rows))
