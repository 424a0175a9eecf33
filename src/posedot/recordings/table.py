"""What every reader shares: the pose table, its errors, and the row checks."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..validation import pose_problems, problem_message

POSE_COLUMNS = ("px", "py", "pz", "qw", "qx", "qy", "qz")
MISSING = {"", "nan", "-nan", "+nan"}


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
    time_name: str = ""  # the output's name for the time column, whose text is t_text: t, t_ns, t_ms, ...

    def __post_init__(self):
        self.time_name = self.time_name or self.time_column


def progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="B", unit_scale=True, disable=not sys.stderr.isatty(), leave=False)


@dataclass
class Spec:
    time_column: str  # "t" (float s) or "t_ns" (int ns), also the output's time column
    time_index: int
    pose_index: list[int]  # px py pz qw qx qy qz, in the file's fields
    pose_names: list[str]  # the file's names for them, for messages
    extra_index: list[int]
    extra_names: list[str]
    width: int


class open_text:
    """Open a file for reading with a progress bar on a terminal; CsvError if it cannot be opened."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self):
        try:
            self.fh = open(self.path, newline="")
        except OSError as exc:
            raise CsvError(self.path, exc.strerror or str(exc)) from None
        self.bar = progress(self.path.stat().st_size, self.path.name)
        return self.fh, self.bar

    def __exit__(self, *exc):
        self.bar.close()
        self.fh.close()
        return False


def parse_rows(path, rows, spec: Spec, bar, on_error: str) -> PoseTable:
    """Rows (line number, fields) of any format -> PoseTable, with the checks of read_pose_csv.

    spec.pose_index names the fields of px, py, pz, qw, qx, qy, qz: the reader has put them in that order.
    """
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
        extra_vals.append([float_or_nan(row[c]) for c in spec.extra_index])
        try:
            value = int(t_text[k]) if ns else float(t_text[k])
            if not (-(2**63) <= value < 2**63 if ns else math.isfinite(value)):
                raise ValueError
            t_vals[k] = value
        except ValueError:
            kind = "an integer number of nanoseconds (within int64)" if ns else "a finite number of seconds"
            bad[k] = f"line {line}: {spec.time_column} {t_text[k]!r} is not {kind}"
            continue
        fields = [row[c].strip() for c in cols]
        if any(f.lower() in MISSING for f in fields):
            continue  # dropout: tracking lost
        try:
            poses[k] = [float(f) for f in fields]
            present[k] = True
        except ValueError:
            name, text = next((n, f) for n, f in zip(spec.pose_names, fields) if not is_float(f))
            bad[k] = f"line {line}: column {name}: {text!r} is not a number"
    return finish(path, spec, t_text, t_vals, poses, present, extra_vals, bad, lines, on_error)


def finish(path, spec, t_text, t_vals, poses, present, extra_vals, bad, lines, on_error) -> PoseTable:
    ns = spec.time_column == "t_ns"
    time_column = spec.time_column
    n = len(t_text)
    t = np.array(t_vals, dtype=np.int64 if ns else np.float64)
    x = np.array(poses, dtype=np.float64).reshape(n, 7)
    p, q = x[:, :3], x[:, 3:]
    present_a = np.array(present, dtype=bool)
    reason, norm = pose_problems(p, q, present_a)
    for k in np.flatnonzero(reason != ""):
        bad.setdefault(int(k), f"line {lines[k]}: " + problem_message(str(reason[k]), p[k], q[k], norm[k]))
    # times must increase over the rows kept; a skipped row does not count
    last = None
    in_order = not bad and (n < 2 or bool(np.all(t[1:] > t[:-1])))  # the usual file: no row to look at one by one
    for k in range(0 if in_order else n):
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
    with np.errstate(invalid="ignore", divide="ignore"):  # a skipped row's zero norm
        q = np.where(present_a[:, None], q / norm[:, None], np.nan)
    ex = np.array(extra_vals, dtype=np.float64).reshape(n, len(spec.extra_index))
    extra = {c: ex[:, k] for k, c in enumerate(spec.extra_names)}
    return PoseTable(time_column, t_text, t, p, q, present_a, skipped, [bad[k] for k in sorted(bad)], extra)


def float_or_nan(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
