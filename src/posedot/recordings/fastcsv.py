"""The fast path of the posedot CSV reader: numpy's compiled loader, for files that need no line-by-line care.

Any row the loader cannot take (an empty field, a wrong field count, text where a
number goes, a blank line, an infinite value) sends the whole file back to the
line-numbered reader, which names the line; a file read here gives the same table.
"""

from __future__ import annotations

import io

import numpy as np

from .table import PoseTable, Spec, finish


def read_fast(path, spec: Spec, on_error: str) -> PoseTable | None:
    """The table of a plain posedot CSV (one header line), or None: read it line by line instead."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:
        return None
    lines = data.split(b"\n")
    if lines and not lines[-1].strip():
        lines.pop()
    rows = lines[1:]
    if not rows or any(not r.strip() for r in rows) or b'"' in data:
        return None
    ns = spec.time_column == "t_ns"
    cols = list(spec.pose_index) + list(spec.extra_index) + ([] if ns else [spec.time_index])
    try:
        load = dict(delimiter=",", skiprows=1, encoding="utf-8", comments=None)  # from the bytes read once, not the file again
        values = np.loadtxt(io.BytesIO(data), usecols=cols, dtype=np.float64, ndmin=2, **load)
        t = np.loadtxt(io.BytesIO(data), usecols=[spec.time_index], dtype=np.int64, ndmin=1, **load) if ns else values[:, -1]
        widths = {r.count(b",") for r in rows}
    except (ValueError, OverflowError):
        return None
    if widths != {spec.width - 1} or len(values) != len(rows) or np.isinf(values).any() or not np.isfinite(t).all():
        return None  # a NaN time, like any bad row, is the line-numbered reader's to name
    ti = spec.time_index
    t_text = [r.split(b",", ti + 1)[ti].strip().decode() for r in rows]
    poses = values[:, :7]
    present = ~np.isnan(poses).any(axis=1)
    poses = np.where(present[:, None], poses, np.nan)
    extra = values[:, 7 : 7 + len(spec.extra_index)]
    lines_no = np.arange(2, len(rows) + 2).tolist()
    return finish(path, spec, t_text, t, poses, present, extra, {}, lines_no, on_error)
