"""Query parameters, and the conversions between history rows and estimates."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import posedot
from posedot.regression import N_OUT

from .config import Settings
from .timerange import TimeRange, parse_range, parse_time


def key_to_s(keys):
    a = np.asarray(keys)
    return a.astype(np.float64) * 1e-9 if np.issubdtype(a.dtype, np.integer) else a.astype(np.float64)


def rows_to_estimates(keys, rows, estimator, mode) -> posedot.Estimates:
    window = math.nan if estimator.window is None else estimator.window
    return posedot.Estimates.from_rows(
        keys, rows[:, N_OUT + 1 : N_OUT + 4], rows[:, N_OUT + 4 :], rows[:, :N_OUT], rows[:, N_OUT].astype(np.int64),
        window, mode, estimator.window_samples or 0,
    )


def sample_margin(keys, samples: int) -> float:
    """Seconds that a window of this many samples spans, from the body's median step."""
    step = np.median(np.diff(key_to_s(keys[-1000:]))) if len(keys) > 1 else 0.0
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

    @classmethod
    def parse(cls, params, settings: Settings) -> "QueryOptions":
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
        window, window_samples = settings.estimator.window, settings.estimator.window_samples
        if get("window"):
            window_samples = None
            try:
                window = float(get("window"))
            except ValueError:
                window = -1.0
            if not (window > 0 and math.isfinite(window)):
                raise ValueError(f"window={get('window')!r} is not a positive number of seconds")
        instant = parse_time(get("t")) if get("t") else None
        # with limit, the first N in time order are returned, so the cap cannot be exceeded
        return cls(time_range, limit, cap if not get("limit") else math.inf, mode, window, window_samples,
                   mode or settings.estimator.modes[0], instant)
