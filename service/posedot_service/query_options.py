"""A query's parameters: which each path takes, and what they ask for (QueryOptions)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from posedot.smoother_settings import settle_time
from posedot.timebase import seconds

from .config import Settings
from .timerange import TimeRange, parse_range, parse_time

#: The parameters each path takes. Names that start with another character than a letter or digit are zenoh's
#: (its selector rules reserve them: `_anyke`, ...) and pass; any other name is refused, so that a misspelt
#: or misplaced one (`windw=`, `t=` on state) is never answered as if it were not there.
PARAMETERS = {
    "state": ("_time", "limit", "mode"),
    "pose": ("_time", "limit"),
    "estimate": ("_time", "t", "limit", "mode", "window", "method"),
    "@status": ("since",),
}


def check_parameters(params, what: str) -> None:
    """ValueError naming a parameter the path does not take, or one given twice (zenoh leaves that undefined)."""
    known = PARAMETERS[what]
    seen = set()
    for name, _ in params:
        if name in seen:
            raise ValueError(f"{name} is given twice")
        seen.add(name)
        if name not in known and (name[:1].isalnum() or name == "_time"):
            raise ValueError(f"{what} takes no parameter {name!r} (it takes {', '.join(known)})")


def sample_margin(keys, samples: int) -> float:
    """Seconds that a window of this many samples spans, from the body's median step."""
    step = np.median(np.diff(seconds(keys[-1000:]))) if len(keys) > 1 else 0.0
    return float(samples * step) if np.isfinite(step) and step > 0 else 0.0


@dataclass
class QueryOptions:
    time: TimeRange | None
    limit: int
    cap: int
    mode: str | None  # state: which estimator's history
    window: float | None  # estimate: window to re-estimate with (seconds) ...
    window_samples: int | None  # ... or samples
    est_mode: str
    instant: float | None
    smoother_margin: float = 0.0  # estimate with the smoother: poses from this much before the range (settle_time)
    method: str = "window"  # estimate: the re-estimate's method

    @classmethod
    def parse(cls, params, settings: Settings, what: str = "estimate") -> "QueryOptions":
        cap = settings.history.query_cap
        get = params.get
        time_range = parse_range(get("_time")) if get("_time") else None
        limit = cap
        if get("limit"):
            try:
                limit = int(get("limit"))
            except ValueError:
                raise ValueError(f"limit={get('limit')!r} is not a whole number") from None
            if limit < 1:
                raise ValueError("limit must be at least 1")
            if limit > cap:
                raise ValueError(f"limit={limit} is over the server's cap of {cap}")
        mode = get("mode")
        if mode is not None and mode not in ("centered", "causal"):
            raise ValueError(f"mode={mode!r}: expected centered or causal")
        e = settings.estimator
        if what == "state" and mode is not None and mode not in e.modes:  # its history is empty, not the answer
            raise ValueError(f"mode={mode}: this service estimates {' and '.join(e.modes)} only ([estimator] modes); "
                             f"estimate?mode={mode} re-estimates from the poses")
        method, window, window_samples, margin = _reestimate_method(get("method"), get("window"), settings)
        instant = parse_time(get("t")) if get("t") else None
        # with limit, the first N in time order are returned, so the cap cannot be exceeded
        return cls(time_range, limit, cap if not get("limit") else math.inf, mode, window, window_samples,
                   mode or e.modes[0], instant, margin, method)


def _reestimate_method(method, window_text, settings: Settings) -> tuple:
    """(method, window, window_samples, smoother_margin) of a re-estimate: the service's own unless asked otherwise.

    window= asks for the window method; method=window without it takes the service's window
    (0.1 s on a smoother service), method=smoother the service's lag and smoothing (the defaults on a window service).
    """
    e = settings.estimator
    if method is not None and method not in ("window", "smoother"):
        raise ValueError(f"method={method!r}: expected window or smoother")
    if window_text and method == "smoother":
        raise ValueError("window= is a setting of method=window; the smoother re-estimates with the service's lag and smoothing")
    method = method or ("window" if window_text else e.method)
    if method == "smoother":
        own = e.method == "smoother"
        return method, None, None, settle_time(e.smoothing if own else None, e.span("centered") if own else None,
                                               e.max_lag if own else None)
    window, window_samples = (e.window, e.window_samples) if e.method == "window" else (0.1, None)
    if window_text:
        window_samples = None
        try:
            window = float(window_text)
        except ValueError:
            window = -1.0
        if not (window > 0 and math.isfinite(window)):
            raise ValueError(f"window={window_text!r} is not a positive number of seconds")
        if window > settings.history.max_reestimate_window:
            raise ValueError(f"window={window:g} is over the server's max_reestimate_window of {settings.history.max_reestimate_window:g} s")
    return method, window, window_samples, 0.0


class QueryLimit(ValueError):
    """A query past one of the server's limits; the message names it."""
