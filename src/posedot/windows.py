"""The regression window: Δt seconds (the paper's), or a fixed number of samples.

A time window "centered" holds the samples of [t_i - Δt/2, t_i + Δt/2]
(Algorithm 3), "causal" those of [t_i - Δt, t_i]; its edges are decided up to
the timestamps' resolution (see `timebase.beyond`). A sample window of N holds
the (N-1)/2 samples on each side of pose i ("centered", N odd) or pose i and
the N-1 before it ("causal"): symmetric by construction on uniform data.
Both split at gaps longer than max_gap and at dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .timebase import edge_resolution, span
from .validation import finite_number

MODES = ("centered", "causal")
DEFAULT_WINDOW = 0.1
#: Sample windows have no duration: their local time scale (which only keeps the
#: sums O(1), and changes no result beyond rounding) and their default max_gap.
SAMPLE_WINDOW_SCALE = 0.05
SAMPLE_WINDOW_MAX_GAP = DEFAULT_WINDOW


@dataclass(frozen=True)
class Window:
    seconds: float  # Δt; NaN for a sample window
    samples: int  # N; 0 for a time window
    mode: str
    max_gap: float
    min_samples: int

    @classmethod
    def of(cls, window, mode, max_gap, min_samples, window_samples=None) -> "Window":
        """Validated settings; window=None means the default 0.1 s unless window_samples is given."""
        if mode not in MODES:
            raise ValueError(f"mode must be 'centered' or 'causal', not {mode!r}")
        if not (isinstance(min_samples, (int, np.integer)) and not isinstance(min_samples, bool) and min_samples >= 3):
            raise ValueError(f"min_samples must be an integer >= 3 (three parameters per channel), not {min_samples!r}")
        if window_samples is not None:
            if window is not None:
                raise ValueError("give window (seconds) or window_samples, not both")
            n = window_samples
            if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 3):
                raise ValueError(f"window_samples must be an integer >= 3, not {n!r}")
            if mode == "centered" and n % 2 == 0:
                raise ValueError(f"window_samples must be odd in centered mode (the target in the middle), not {n}")
            if min_samples > n:
                raise ValueError(f"min_samples={min_samples} exceeds window_samples={n}: no window could be estimated")
            seconds, samples, gap_default = float("nan"), int(n), SAMPLE_WINDOW_MAX_GAP
        else:
            window = DEFAULT_WINDOW if window is None else window
            if not (finite_number(window) and window > 0):
                raise ValueError(f"window must be a positive number of seconds, not {window!r}")
            seconds, samples, gap_default = float(window), 0, float(window)
        if max_gap is None:
            max_gap = gap_default
        if not (finite_number(max_gap) and max_gap > 0):
            raise ValueError(f"max_gap must be a positive number of seconds, not {max_gap!r}")
        return cls(seconds, samples, mode, float(max_gap), int(min_samples))

    @property
    def by_count(self) -> bool:
        return self.samples > 0

    @property
    def scale(self) -> float:
        """h: seconds per unit of local time (Δt/2 for a time window)."""
        return SAMPLE_WINDOW_SCALE if self.by_count else self.seconds / 2

    def reach(self, ns: bool):
        """(back, fwd, rel, res): time reach before and after the target in key units, and the edge resolution."""
        rel, res = edge_resolution(ns)
        if self.by_count:
            return span(0.0, ns), span(0.0, ns), rel, res
        if self.mode == "centered":
            half = span(self.seconds / 2, ns)
            return half, half, rel, res
        return span(self.seconds, ns), span(0.0, ns), rel, res

    def counts(self):
        """(back_n, fwd_n, narrow_n): samples before and after the target, and the count under which
        a window is narrow (summed about its own target); all -1 for a time window."""
        if not self.by_count:
            return -1, -1, -1
        n = self.samples
        back, fwd = ((n - 1) // 2, (n - 1) // 2) if self.mode == "centered" else (n - 1, 0)
        return back, fwd, (n + 1) // 2

    def block(self) -> float | int:
        """How far apart anchors of the local frame are: 2 windows (seconds or samples)."""
        return 2 * self.samples if self.by_count else 2 * self.seconds

    def describe(self) -> str:
        return f"{self.samples} samples" if self.by_count else f"{self.seconds:g} s"
