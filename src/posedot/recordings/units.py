"""Units of a recording: its positions and times into SI, and the warnings when the data do not look like the units assumed."""

from __future__ import annotations

import re

import numpy as np

from ..timebase import seconds
from ..validation import TIME_LIMIT
from .table import PoseTable

POSITION_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
NS_PER = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}
_INTEGER = re.compile(r"^[+-]?\d+$")
MAX_MEDIAN_SPEED = 50.0  # m/s: faster than any tracked body, typical of millimetres read as metres
PERIOD_RANGE = (1e-4, 1.0)  # s: 10 kHz to 1 Hz, what motion capture records


def check_units(position_unit: str, time_unit: str) -> None:
    if position_unit not in POSITION_UNITS:
        raise ValueError(f"position unit must be one of {', '.join(POSITION_UNITS)}, not {position_unit!r}")
    if time_unit not in NS_PER:
        raise ValueError(f"time unit must be one of {', '.join(NS_PER)}, not {time_unit!r}")


def to_si(table: PoseTable, position_unit: str = "m", time_unit: str = "s", fixed_time: str | None = None) -> PoseTable:
    """The table in metres and seconds (float t) or integer nanoseconds (t_ns), changed in place.

    Times written as integers in ms, us or ns become int ns exactly; others float
    seconds. fixed_time names why the format's times have a unit of their own (a
    t_ns column, EuRoC's [ns]); then a time_unit other than theirs raises ValueError.
    """
    check_units(position_unit, time_unit)
    if position_unit != "m":
        table.p = table.p * POSITION_UNITS[position_unit]
    if time_unit == "s":
        return table
    if fixed_time is not None or table.time_column == "t_ns":
        if time_unit == "ns":
            return table
        raise ValueError(f"the times are nanoseconds ({fixed_time or 'a t_ns column'}); a time unit of {time_unit!r} contradicts that")
    kept = np.flatnonzero(~table.skipped)
    texts = [table.t_text[k] for k in kept.tolist()]
    per = NS_PER[time_unit]
    if all(_INTEGER.match(x) for x in texts):
        ns = [int(x) * per for x in texts]
        if ns and max(abs(v) for v in ns) >= TIME_LIMIT:
            raise ValueError(f"times in {time_unit} past ±2^62 ns once in nanoseconds")
        t = np.zeros(len(table.t_text), np.int64)
        t[kept] = ns
        table.t, table.time_column = t, "t_ns"
    else:
        table.t = table.t * (per * 1e-9)
    table.time_name = f"t_{time_unit}"
    return table


def implausible(table: PoseTable) -> list[str]:
    """Warnings when positions and times do not look like metres and seconds: what was seen, and the setting to say otherwise."""
    keep = table.present & ~table.skipped
    secs = seconds(table.t[keep])
    if len(secs) < 3:
        return []
    dt = np.diff(secs)
    out = []
    period = float(np.median(dt))
    lo, hi = PERIOD_RANGE
    if not lo <= period <= hi:
        out.append(f"the median time step is {period:.3g} s ({1 / period:.3g} Hz), outside motion capture's {lo:g}-{hi:g} s: "
                   "are the times in another unit? Say it with --time-unit (s, ms, us, ns) or [input] time_unit")
    speed = float(np.median(np.linalg.norm(np.diff(table.p[keep], axis=0), axis=1) / np.where(dt > 0, dt, np.nan)))
    if speed > MAX_MEDIAN_SPEED:
        out.append(f"the median speed is {speed:.3g} m/s, over {MAX_MEDIAN_SPEED:g} m/s: are the positions in mm or cm? "
                   "Say it with --position-unit (m, cm, mm) or [input] position_unit")
    return out
