"""The [estimator] and [imu.<body>] settings: how poses become estimates."""

from __future__ import annotations

import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, NonNegativeFloat, PositiveFloat, model_validator

from posedot.smoother_settings import DEFAULT_LAG, MIN_SAMPLES, Smoothing

_SMOOTHER_ONLY = ("lag", "max_lag", "smoothing")


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EstimatorSettings(_Section):
    # "window": the paper's sliding window (Sittel et al. 2013); "smoother": the fixed-lag Kalman smoother
    method: Literal["window", "smoother"] = "window"
    window: PositiveFloat | None = None  # seconds; 0.1 unless window_samples is set (method "window")
    window_samples: int | None = Field(default=None, ge=3)  # instead of window: N samples (odd if centered)
    modes: list[Literal["centered", "causal"]] = Field(default=["centered"], min_length=1)
    max_gap: PositiveFloat | None = None  # default: the window (0.1 s with window_samples); smoother: max(lag, 0.1 s)
    min_samples: int = Field(default=3, ge=3)  # smoother: 5 unless set, and at least 5
    lag: NonNegativeFloat | None = None  # smoother: seconds of poses after each that it uses (default 0.06)
    max_lag: NonNegativeFloat | None = None  # smoother, adaptive: the lag grows with the time scales to this (0.5)
    # smoother: time scales of position, orientation (s), or "adaptive": from the defaults up, as the motion asks
    smoothing: tuple[PositiveFloat, PositiveFloat] | Literal["adaptive"] | None = None

    @model_validator(mode="after")
    def _one_method(self):
        if self.method == "smoother":
            if self.window is not None or self.window_samples is not None:
                raise ValueError("method = \"smoother\" takes lag, max_lag and smoothing, not window or window_samples")
            if "min_samples" not in self.model_fields_set:
                self.min_samples = MIN_SAMPLES
            elif self.min_samples < MIN_SAMPLES:
                raise ValueError(f"min_samples must be at least {MIN_SAMPLES} with the smoother, not {self.min_samples}")
            Smoothing.of(self.lag, self.smoothing, self.max_gap, self.min_samples, max_lag=self.max_lag)  # as the engines will
            return self
        for name in _SMOOTHER_ONLY:
            if getattr(self, name) is not None:
                raise ValueError(f"{name} applies to method = \"smoother\"")
        if self.window is not None and self.window_samples is not None:
            raise ValueError("give window (seconds) or window_samples, not both")
        if self.window_samples is None and self.window is None:
            self.window = 0.1
        if self.window_samples is not None and "centered" in self.modes and self.window_samples % 2 == 0:
            raise ValueError(f"window_samples must be odd with the centered mode, not {self.window_samples}")
        return self

    def window_kwargs(self) -> dict:
        """The window (or the smoother's settings) as posedot's estimators take them."""
        if self.method == "smoother":
            return {"method": "smoother", "lag": self.lag, "max_lag": self.max_lag, "smoothing": self.smoothing}
        return {"window": self.window, "window_samples": self.window_samples}

    def span(self, mode: str) -> float:
        """Seconds of poses after each one that its estimate waits for (Estimates.window for the smoother)."""
        if self.method == "smoother":
            return 0.0 if mode == "causal" else (DEFAULT_LAG if self.lag is None else self.lag)
        return self.window if self.window is not None else float("nan")

    def fingerprint(self) -> str:
        """What the published states depend on; the window method's is as it was before the smoother."""
        skip = {"modes", "method", *_SMOOTHER_ONLY} if self.method == "window" else {"modes"}
        return json.dumps(self.model_dump(exclude=skip), sort_keys=True)


class ImuSettings(_Section):
    lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    gravity: PositiveFloat = 9.80665
    # s: a real IMU's offset as posedot compare prints it (added to its stamps to reach the mocap's clock);
    # the readings are then stamped t - time_offset, their values unchanged
    time_offset: FiniteFloat = 0.0
