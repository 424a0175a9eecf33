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
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    path = Path(path)
    try:
        fh = open(path, newline="")
    except OSError as exc:
        raise CsvError(path, exc.strerror or str(exc)) from None
    with fh, _progress(path.stat().st_size, path.name) as bar:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise CsvError(path, "file is empty; expected a header naming t (or t_ns), px, py, pz, qw, qx, qy, qz") from None
        time_column = "t_ns" if "t_ns" in header and "t" not in header else "t"
        missing = [c for c in (time_column, *POSE_COLUMNS, *extra_columns) if c not in header]
        if missing:
            raise CsvError(path, f"header lacks column(s) {', '.join(missing)}; it has {', '.join(header)}", line=1)
        ti = header.index(time_column)
        extra_idx = [header.index(c) for c in extra_columns]
        extra_vals: list[list[float]] = []
        cols = [header.index(c) for c in POSE_COLUMNS]
        width = len(header)
        ns = time_column == "t_ns"
        t_text: list[str] = []
        t_vals: list = []
        poses: list[list[float]] = []
        present: list[bool] = []
        bad: dict[int, str] = {}
        lines: list[int] = []
        read = 0
        for row in reader:
            k = len(t_text)
            line = reader.line_num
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
                extra_vals.append([math.nan] * len(extra_idx))
                continue
            extra_vals.append([_float_or_nan(row[c]) for c in extra_idx])
            try:
                t_vals[k] = int(t_text[k]) if ns else float(t_text[k])
                if not ns and not math.isfinite(t_vals[k]):
                    raise ValueError
            except ValueError:
                kind = "an integer number of nanoseconds" if ns else "a finite number of seconds"
                bad[k] = f"line {line}: {time_column} {t_text[k]!r} is not {kind}"
                continue
            fields = [row[c].strip() for c in cols]
            if any(f.lower() in _MISSING for f in fields):
                continue  # dropout: tracking lost
            try:
                poses[k] = [float(f) for f in fields]
                present[k] = True
            except ValueError:
                col = next(c for c, f in zip(POSE_COLUMNS, fields) if not _is_float(f))
                bad[k] = f"line {line}: column {col}: {row[header.index(col)]!r} is not a number"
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
    ex = np.array(extra_vals, dtype=np.float64).reshape(n, len(extra_idx))
    extra = {c: ex[:, k] for k, c in enumerate(extra_columns)}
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
