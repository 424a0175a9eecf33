"""The fast path of the posedot CSV reader: one compiled pass over the bytes (fastparse), for files that need no line-by-line care.

Any row that pass cannot take (a wrong field count, text where a number goes,
quotes, an infinite value) sends the whole file back to the line-numbered
reader, which names the line; a file read here gives the same table.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .fastparse import IGNORED, TIME, columns
from .table import PoseTable, Spec, finish


def read_fast(path, spec: Spec, on_error: str) -> PoseTable | None:
    """The table of a plain posedot CSV (one header line), or None: read it line by line instead."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    roles = [IGNORED] * spec.width
    for k, index in enumerate(list(spec.pose_index) + list(spec.extra_index)):
        roles[index] = k
    roles[spec.time_index] = TIME
    try:
        with open(path, "rb") as fh, ThreadPoolExecutor(2) as pool:
            fh.readline()  # the header, which the caller has read
            got = columns(fh, roles, spec.time_column == "t_ns", 7 + len(spec.extra_index), pool)
    except OSError:
        return None
    if got is None:
        return None
    values, t, t_text, lines = got
    if np.isinf(values).any() or not np.isfinite(t).all():
        return None  # an overflowing value, like any bad row, is the line-numbered reader's to name
    poses = values[:, :7]
    present = ~np.isnan(poses).any(axis=1)
    poses = np.where(present[:, None], poses, np.nan)
    extra = values[:, 7:]
    return finish(path, spec, t_text, t, poses, present, extra, {}, lines.tolist(), on_error)
