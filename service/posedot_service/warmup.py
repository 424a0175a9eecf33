"""Compile and load the kernels before the first pose, with the argument types the service uses."""

from __future__ import annotations

import numpy as np

import posedot
from posedot.multistream import PARALLEL_ROWS, MultiStreamingEstimator
from posedot.smoother import MultiSmoother

from . import fastwire, wire
from .bodies import SlotBytes, count_seq_gaps, number_per_slot
from .history import Histories


def warm_up() -> None:
    """Load the compiled kernels now, so that the first poses do not wait for them.

    The smoother's too, whatever the service's own method: a re-estimate may ask for it (method=smoother), and
    compiling it in a query thread (a minute on a fresh install) would hold that thread past the watchdog.
    """
    t = np.arange(40) / 100.0
    p, q = np.zeros((40, 3)), np.tile([1.0, 0, 0, 0], (40, 1))
    for mode in ("centered", "causal"):
        for keys in (t, (t * 1e9).astype(np.int64)):
            engine = MultiSmoother(2, mode=mode, ns=keys.dtype.kind == "i", capacity=8)
            engine.push(np.zeros(40, np.int64), keys, p, q)
            engine.flush()
            posedot.estimate(keys, p, q, mode=mode, method="smoother")
            engine = MultiStreamingEstimator(2, window=0.1, mode=mode, ns=keys.dtype.kind == "i", capacity=8)
            _, est, _ = engine.push(np.zeros(40, np.int64), keys, p, q)
            engine.flush()
            wire.pack_states_many(est, [wire.body_entry("warm-up")] * len(est))
            # the argument types of the service's own calls (a writable table), or numba loads another signature later
            names = SlotBytes(1)
            names.add(0, wire.name_bytes("w"), wire.body_entry("w"))
            wire.pack_state_messages(est, np.arange(len(est)), np.zeros(len(est), np.int64), names.table, names.name_at, names.tail_at,
                                     seq=np.arange(len(est)))
            posedot.estimate(keys, p, q, mode=mode)
    number_per_slot(np.zeros(2, np.int64), np.zeros(1, np.int64), np.empty(2, np.int64))
    for ns in (False, True):  # the history's tables (append, and a resize); else its thread compiles them, for over 5 s cold
        keys = np.arange(70) * 10_000_000 if ns else np.arange(70) / 100.0
        Histories(8, 1.0, 100, ns).append(np.zeros(70, np.int64), keys, np.zeros((70, 8)))
    n = PARALLEL_ROWS + 8  # a big cycle's parallel window solves (one signature for both time types), numba's threads
    MultiStreamingEstimator(1, window=0.1, mode="causal", capacity=256).push(np.zeros(n, np.int64), np.arange(n) / 1000.0, np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)))
    fastwire.parse_frame(wire.dumps({"t": 0.0, "bodies": {"w": {"p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0]}}}))
    fastwire.parse_poses([wire.dumps({"t": 0.0, "p": [0.0, 0.0, 0.0], "q": [1.0, 0.0, 0.0, 0.0]})])
    count_seq_gaps(np.zeros(1, np.int64), np.zeros(1, np.int64), np.full(1, -1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64))
