"""The estimators: one per mode and time type, over every body's slot (MultiStreamingEstimator, or MultiSmoother)."""

from __future__ import annotations

from posedot.multistream import MultiStreamingEstimator
from posedot.smoother import MultiSmoother

from .config import EstimatorSettings


class Engines:
    """Estimators made on first use and grown with the bodies (not sized for max_bodies: growing copies every slot)."""

    def __init__(self, settings: EstimatorSettings):
        self.settings = settings
        self._engines: dict = {}  # (mode, ns) -> MultiStreamingEstimator

    def get(self, mode: str, ns: bool, bodies: int) -> MultiStreamingEstimator:
        engine = self._engines.get((mode, ns))
        if engine is None:
            e = self.settings
            if e.method == "smoother":
                engine = MultiSmoother(max(8, bodies), e.lag, e.smoothing, mode=mode, ns=ns, max_gap=e.max_gap,
                                       min_samples=e.min_samples, max_lag=e.max_lag)
            else:
                # solves on the worker's thread: numba's OpenMP pool spins between cycles on the cores zenoh's
                # threads and the other processes need (frames offered at 450-600k poses/s: 301-443k/s received on
                # one thread against 231-235k/s on two, bench service --case knee_frames, single runs)
                engine = MultiStreamingEstimator(max(8, bodies), **e.window_kwargs(), mode=mode, ns=ns, quat_order="wxyz",
                                                 max_gap=e.max_gap, min_samples=e.min_samples, parallel=False)
            self._engines[(mode, ns)] = engine
        elif engine.slots < bodies:
            engine.add_slots(max(bodies, 2 * engine.slots) - engine.slots)
        return engine

    def flush(self):
        """Every pending estimate of every engine: [(mode, slots, estimates)]."""
        out = []
        for (mode, _), engine in self._engines.items():
            slots, est, _ = engine.flush()
            out.append((mode, slots, est))
        return out

    def pending(self, slot: int, ns: bool | None) -> dict:
        """mode -> poses of the body not yet estimated."""
        return {m: e.pending(slot) if slot < e.slots else 0 for (m, e_ns), e in self._engines.items() if e_ns == ns}
