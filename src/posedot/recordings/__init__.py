"""Recordings in: posedot CSV, TUM, EuRoC, ROS 1/2 bags; estimates out as CSV.

`read_poses` reads any of them (the format told from the file, or named);
each format's reader is in its own module, and all return a `PoseTable`.
"""

from __future__ import annotations

from .bags import is_bag, read_bag
from .output import output_columns, write_estimates_csv
from .table import POSE_COLUMNS, CsvError, PoseTable
from .text import FORMATS, column_map, detect_format, read_euroc, read_pose_csv, read_tum
from .units import NS_PER, POSITION_UNITS, check_units, implausible, to_si

__all__ = [
    "FORMATS", "NS_PER", "POSE_COLUMNS", "POSITION_UNITS", "CsvError", "PoseTable", "check_units", "column_map", "detect_format",
    "implausible", "is_bag", "output_columns", "read_bag", "read_euroc", "read_pose_csv", "read_poses", "read_tum", "to_si",
    "write_estimates_csv",
]


def read_poses(
    path, format: str | None = None, quat_order: str | None = None, on_error: str = "raise", extra_columns=(), topic=None, frame=None,
    columns=None, position_unit: str = "m", time_unit: str = "s",
) -> PoseTable:
    """Read a recording in any supported format (detected from the file unless format says), in metres and seconds.

    Quaternions are read by name where the format names them (posedot CSV, EuRoC,
    bags): there quat_order can only agree ("wxyz"). TUM's fields are positional,
    xyzw unless quat_order says otherwise. columns maps posedot's CSV names onto
    the file's. position_unit and time_unit say the file's units (see units.to_si).
    Bags (ROS 1 .bag, ROS 2 directory) need topic, and frame for a tf topic.
    """
    check_units(position_unit, time_unit)
    if format is None and columns:
        format = "csv"  # column names are only for CSV
    fmt = "bag" if format == "bag" or (format is None and is_bag(path)) else format or detect_format(path)
    if fmt != "bag" and fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)} or bag, not {fmt!r}")
    if fmt not in ("csv", "tum") and quat_order not in (None, "wxyz"):
        raise ValueError(f"{fmt} names its quaternion fields, so they are read by name; quat_order {quat_order!r} (--quat-order) "
                         "contradicts them: leave it out")
    if fmt != "csv" and (extra_columns or columns):
        raise ValueError(f"extra columns and column names (--columns) are only for posedot CSV files, not {fmt}")
    if fmt == "bag":
        return to_si(read_bag(path, topic, frame), position_unit, time_unit, fixed_time="ROS stamps")
    if fmt == "csv":
        table = read_pose_csv(path, quat_order=quat_order, on_error=on_error, extra_columns=extra_columns, columns=columns)
        return to_si(table, position_unit, time_unit)
    if fmt == "tum":
        return to_si(read_tum(path, on_error=on_error, quat_order=quat_order), position_unit, time_unit)
    return to_si(read_euroc(path, on_error=on_error), position_unit, time_unit, fixed_time="EuRoC's #timestamp [ns]")
