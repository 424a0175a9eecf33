"""Recordings in: posedot CSV, TUM, EuRoC, ROS 1/2 bags; estimates out as CSV.

`read_poses` reads any of them (the format told from the file, or named);
each format's reader is in its own module, and all return a `PoseTable`.
"""

from __future__ import annotations

from .bags import is_bag, read_bag
from .output import output_columns, write_estimates_csv
from .table import POSE_COLUMNS, CsvError, PoseTable
from .text import FORMATS, detect_format, read_euroc, read_pose_csv, read_tum

__all__ = [
    "FORMATS", "POSE_COLUMNS", "CsvError", "PoseTable", "detect_format", "is_bag", "output_columns", "read_bag",
    "read_euroc", "read_pose_csv", "read_poses", "read_tum", "write_estimates_csv",
]


def read_poses(
    path, format: str | None = None, quat_order: str = "wxyz", on_error: str = "raise", extra_columns=(), topic=None, frame=None
) -> PoseTable:
    """Read a recording in any supported format (detected from the file unless format says).

    Bags (ROS 1 .bag, ROS 2 directory) need topic, and frame for a tf topic.
    """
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
