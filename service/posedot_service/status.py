"""Pieces of the @status reply."""

from __future__ import annotations

import numpy as np


def percentiles(seconds: np.ndarray) -> dict:
    """p50/p99/max in ms of the last samples' processing latency (arrival to put)."""
    if len(seconds) == 0:
        return {"samples": 0}
    p50, p99 = np.percentile(seconds, [50, 99]) * 1e3
    return {"samples": int(len(seconds)), "p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(seconds.max() * 1e3), 3)}
