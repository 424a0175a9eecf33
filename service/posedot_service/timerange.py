"""The `_time` selector parameter, in zenoh's time-range syntax.

`[a..b]` (closed), `]a..b[` (open ends), `[a..]`, `[..b]`, `[a;10s]` (start
and duration). A bound is `now()`, `now(-10s)`, an RFC3339 time, or a plain
number: seconds in the stream's own time base. `now()` and RFC3339 are Unix
seconds, so they suit streams stamped on the Unix epoch.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from datetime import datetime

_UNITS = {"ns": 1e-9, "u": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, "w": 604800.0}
_DURATION = re.compile(r"^\s*([+-]?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)\s*([a-z]*)\s*$")


@dataclass(frozen=True)
class TimeRange:
    start: float = -math.inf
    end: float = math.inf
    start_open: bool = False
    end_open: bool = False

    def contains(self, t: float) -> bool:
        lo = t > self.start if self.start_open else t >= self.start
        hi = t < self.end if self.end_open else t <= self.end
        return lo and hi


def parse_duration(text: str) -> float:
    m = _DURATION.match(text)
    if not m or m.group(2) not in _UNITS | {"": 1.0}:
        raise ValueError(f"{text!r} is not a duration (a number with one of {', '.join(_UNITS)})")
    return float(m.group(1)) * _UNITS.get(m.group(2), 1.0)


def parse_time(text: str, now: float | None = None) -> float:
    text = text.strip()
    if text.startswith("now(") and text.endswith(")"):
        inner = text[4:-1].strip()
        base = time.time() if now is None else now
        return base + (parse_duration(inner) if inner else 0.0)
    try:
        value = float(text)
    except ValueError:
        pass
    else:
        if value != value:  # a NaN bound would select nothing, silently
            raise ValueError(f"{text!r} is not a time")
        return value
    try:
        return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
    except ValueError:
        raise ValueError(f"{text!r} is not a time (now(), now(-10s), RFC3339, or seconds)") from None


def parse_range(text: str, now: float | None = None) -> TimeRange:
    s = text.strip()
    if len(s) < 2 or s[0] not in "[]" or s[-1] not in "[]":
        raise ValueError(f"_time={text!r}: expected [a..b], ]a..b[, [a..], [..b] or [a;duration]")
    start_open, end_open = s[0] == "]", s[-1] == "["
    body = s[1:-1]
    if ";" in body:
        a, dur = body.split(";", 1)
        start = parse_time(a, now)
        return TimeRange(start, start + parse_duration(dur), start_open, end_open)
    if ".." not in body:
        raise ValueError(f"_time={text!r}: expected '..' or ';' between the bounds")
    a, b = body.split("..", 1)
    return TimeRange(
        parse_time(a, now) if a.strip() else -math.inf,
        parse_time(b, now) if b.strip() else math.inf,
        start_open,
        end_open,
    )
