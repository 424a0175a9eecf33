"""Estimates out: one CSV row per input row."""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from ..batch import Estimates
from ..imu import ImuReading
from .fastformat import format_rows_parallel
from .table import PoseTable, progress


def output_columns(time_column: str, with_imu: bool, imu_time: str | None = None) -> list[str]:
    """The CSV's header; imu_time ("imu_t", "imu_t_ns"), if given, names a last column: the IMU-clock stamps."""
    cols = [time_column, "valid", "n"]
    for name in ("v", "omega", "a", "alpha", "v_world", "a_world"):
        cols += [f"{name}_{c}" for c in "xyz"]
    for name in ("v", "omega", "a", "alpha"):
        cols += [f"sigma_{name}_{c}" for c in "xyz"]
    if with_imu:
        cols += [f"imu_accel_{c}" for c in "xyz"] + [f"imu_gyro_{c}" for c in "xyz"]
    if imu_time:
        cols.append(imu_time)
    return cols


def imu_time_texts(table: PoseTable, imu: ImuReading) -> tuple[str, list[str]]:
    """(column name, texts) of the readings' IMU-clock stamps: every digit of them (repr of float s, or int ns),
    nan where the row was skipped and has no time."""
    ns = np.issubdtype(imu.t.dtype, np.integer)
    fmt = str if ns else repr
    texts = [fmt(v) for v in imu.t.tolist()]
    for k in np.flatnonzero(table.skipped).tolist():
        texts[k] = "nan"
    return ("imu_t_ns" if ns else "imu_t"), texts


def write_estimates_csv(path, table: PoseTable, est: Estimates, imu: ImuReading | None = None, imu_time: bool = False) -> None:
    """One row per input row: time as written, valid, n, the estimates, sigma, and the IMU if given;
    with imu_time also the IMU's stamps (imu.t) in a last column, imu_t (s) or imu_t_ns.

    path is a file name or an open text stream (sys.stdout).
    """
    blocks = [getattr(est, k) for k in ("v", "omega", "a", "alpha", "v_world", "a_world")]
    blocks += [getattr(est, "sigma_" + k) for k in ("v", "omega", "a", "alpha")]
    if imu is not None:
        blocks += [imu.accel, imu.gyro]
    tail_name, tail = imu_time_texts(table, imu) if imu is not None and imu_time else (None, None)
    header = ",".join(output_columns(table.time_name, imu is not None, tail_name))
    ints = np.stack([est.valid.astype(np.int64), est.n.astype(np.int64)], axis=1)
    n, chunk = len(ints), 100_000  # rows formatted at once: ~40 MB of text
    to_stream = hasattr(path, "write")  # a text stream such as sys.stdout: written to, not closed
    with (nullcontext(path) if to_stream else open(path, "wb")) as fh, ThreadPoolExecutor(2) as pool, \
            progress(n, "estimates" if to_stream else Path(path).name) as bar:
        bar.unit, bar.unit_scale = "row", False
        write = _binary_writer(fh)
        write((header + "\n").encode())
        pending = deque()  # one chunk formats on the pool while the one before it is written
        for a in range(0, n + chunk, chunk):
            if a < n:
                floats = np.concatenate([b[a : a + chunk] for b in blocks], axis=1)
                pending.append(format_rows_parallel(table.t_text[a : a + chunk], ints[a : a + chunk], floats, pool,
                                                    None if tail is None else tail[a : a + chunk]))
            if len(pending) > 1 or (a >= n and pending):
                for part in pending.popleft():
                    write(part.result())
                bar.update(min(chunk, n - (a - chunk)))
        if to_stream and hasattr(fh, "buffer"):
            fh.buffer.flush()


def _binary_writer(fh):
    """Where bytes go: the file itself, a text stream's buffer (sys.stdout), or else decoded into the text stream."""
    if "b" in getattr(fh, "mode", ""):
        return fh.write
    buffer = getattr(fh, "buffer", None)
    if buffer is not None:
        fh.flush()
        return buffer.write
    return lambda data: fh.write(data.decode())
