"""The smoother's settings: its lag, its time scales (fixed or adaptive) and what follows from them.

Validated once here (`Smoothing.of`), so that the library, the offline CLI and
the service refuse the same values with the same words.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .smoother_adapt import LEVEL_STEP, SCALES
from .smoother_kernel import LEVELS
from .smoother_model import N
from .validation import finite_number

METHODS = ("window", "smoother")
DEFAULT_LAG = 0.06
DEFAULT_MAX_LAG = 0.5  # s: adaptive, the delay's bound (a level's lag reaches ~0.45 s at the longest scales)
LAG_PER_SCALE = 2.0  # adaptive: a level's lag is this many of its orientation time scales, within [lag, max_lag]
DEFAULT_SMOOTHING = (0.012, 0.007)  # s: position, orientation; fixed, or where the adaptive ones start
TAU = 1.0  # s: the noise scale's memory
MIN_SAMPLES = N + 1  # a cubic per axis, and one innovation more for the noise scale


@dataclass(frozen=True)
class Smoothing:
    lag: float
    position: float  # the chains' time scales T, s
    orientation: float
    max_gap: float
    min_samples: int
    adaptive: bool = True  # the time scales follow the motion from (position, orientation) up (smoother_adapt)
    max_lag: float = DEFAULT_MAX_LAG  # adaptive: the lag grows with the time scales up to this

    @classmethod
    def of(cls, lag=None, smoothing=None, max_gap=None, min_samples=None, mode="centered", max_lag=None) -> "Smoothing":
        """Validated settings: lag (s, ≥ 0; causal mode is lag 0, the filter alone), smoothing: "adaptive" (None, the
        default: from DEFAULT_SMOOTHING up to ADAPTIVE_RANGE times it, as the motion asks) or fixed time scales
        (T_position, T_orientation) s; max_lag (adaptive: the longest the lag may grow to with the time scales,
        default max(lag, DEFAULT_MAX_LAG); max_lag=lag keeps it fixed)."""
        if mode not in ("centered", "causal"):
            raise ValueError(f"mode must be 'centered' or 'causal', not {mode!r}")
        min_samples = MIN_SAMPLES if min_samples is None else min_samples
        lag = DEFAULT_LAG if lag is None else lag
        if not finite_number(lag) or lag < 0:
            raise ValueError(f"lag must be a number of seconds >= 0, not {lag!r}")
        adaptive = smoothing is None or (isinstance(smoothing, str) and smoothing == "adaptive")
        smoothing = DEFAULT_SMOOTHING if adaptive else smoothing
        if isinstance(smoothing, str):
            raise ValueError(f"smoothing must be two time scales (position, orientation) in seconds or 'adaptive', not {smoothing!r}")
        try:
            tp, to = smoothing
        except (TypeError, ValueError):
            raise ValueError(f"smoothing must be two time scales (position, orientation) in seconds, not {smoothing!r}") from None
        for name, v in (("position", tp), ("orientation", to)):
            if not finite_number(v) or v <= 0:
                raise ValueError(f"smoothing {name} must be a positive number of seconds, not {v!r}")
        if max_lag is not None and not (finite_number(max_lag) and max_lag >= lag):
            raise ValueError(f"max_lag must be a number of seconds >= lag ({lag:g}), not {max_lag!r}")
        max_lag = max(DEFAULT_MAX_LAG, lag) if max_lag is None else max_lag
        max_gap = default_max_gap(lag) if max_gap is None else max_gap
        if not finite_number(max_gap) or max_gap <= 0:
            raise ValueError(f"max_gap must be a positive number of seconds, not {max_gap!r}")
        if not (isinstance(min_samples, (int, np.integer)) and not isinstance(min_samples, bool) and min_samples >= MIN_SAMPLES):
            raise ValueError(f"min_samples must be an integer >= {MIN_SAMPLES} for the smoother (a cubic per axis and the noise), "
                             f"not {min_samples!r}")
        causal = mode == "causal"
        return cls(0.0 if causal else float(lag), float(tp), float(to), float(max_gap), int(min_samples), adaptive,
                   0.0 if causal else float(max_lag))

    def lags(self) -> tuple[float, ...]:
        """The lag (s) at each level of time scales: LAG_PER_SCALE of its orientation scale, within [lag, max_lag].
        A longer scale averages over more of the future, so it needs a longer lag to gain from it (slow motion:
        `posedot bench slow`); lag 0 (causal) stays 0, and fixed time scales keep the lag."""
        if not self.adaptive or self.lag == 0:
            return (self.lag,) * LEVELS
        return tuple(min(self.max_lag, max(self.lag, LAG_PER_SCALE * self.orientation * s)) for s in SCALES)

    def longest(self) -> float:
        """The longest time scale either chain may run at."""
        return max(self.position, self.orientation) * (ADAPTIVE_RANGE if self.adaptive else 1.0)


def check_method(method, window=None, window_samples=None, lag=None, smoothing=None, max_lag=None) -> None:
    """The method is one of METHODS and is given only its own settings (ValueError naming what is not)."""
    if method not in METHODS:
        raise ValueError(f"method must be 'window' or 'smoother', not {method!r}")
    if method == "smoother" and (window is not None or window_samples is not None):
        raise ValueError("method='smoother' takes lag, max_lag and smoothing, not window or window_samples")
    if method == "window" and (lag is not None or smoothing is not None or max_lag is not None):
        raise ValueError("lag, max_lag and smoothing apply to method='smoother'")


ADAPTIVE_RANGE = LEVEL_STEP ** (LEVELS - 1)
SETTLE = 50  # time scales after which a segment's start no longer shows (measured: 1e-9 of scale at 40, 1e-11 at 50)


def settle_time(smoothing=None, lag=None, max_lag=None) -> float:
    """Seconds of poses before t that make its estimate what the whole history gives, to 1e-9 of scale: the
    start of a segment fades over SETTLE time scales (re-estimates, and a restore whose start was trimmed).
    Adaptive time scales also remember which level the history chose: the same poses from the segment's
    start give the same estimates, but a later start may switch at other samples."""
    cfg = Smoothing.of(lag, smoothing, max_lag=max_lag)
    return SETTLE * cfg.longest() + max(cfg.lags())


def default_max_gap(lag: float) -> float:
    """A longer step restarts the smoother: its lag, and at least 0.1 s."""
    return max(float(lag), 0.1)
