"""A light `Estimates` over one array of result rows: what StreamingEstimator.push returns.

Building an Estimates takes ~15 array views and a 19-field dataclass
constructor, several µs: more than a whole one-pose push. `RowEstimates`
holds the kernel's rows as they are and makes each field a view of them on
first access (then an ordinary attribute: reading, writing and assigning it
behave as on an Estimates). Everything built from one — take(), concat(),
dataclasses.replace() — is a plain Estimates.
"""

from __future__ import annotations

import numpy as np

from .batch import Estimates
from .regression import N_OUT, OUT_VALID, OUTPUTS

#: a result row: the solved regression row (N_OUT), then p (3), q (4), n (the samples in its window) and t (in
#: the keys' type: int64 ns are stored as their bits)
P_COL, Q_COL, N_COL, T_COL = N_OUT, N_OUT + 3, N_OUT + 7, N_OUT + 8
ROW = N_OUT + 9


class _Field:
    """A field computed from the rows when first read, then stored on the instance (a non-data descriptor)."""

    def __init__(self, name: str, make):
        self.name, self.make = name, make

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.make(obj)
        return value


def _block(name: str, start: int, width: int) -> _Field:
    return _Field(name, lambda est: est._rows[:, start:start + width])


def _times(est) -> np.ndarray:
    return (est._rows.view(np.int64) if est._ns else est._rows)[:, T_COL]


class RowEstimates(Estimates):
    """Estimates whose fields are views of rows (k, ROW), made when first read.

    Called with Estimates' fields (as take(), concat() and dataclasses.replace()
    do) it builds a plain Estimates.
    """

    p = _block("p", P_COL, 3)
    q = _block("q", Q_COL, 4)
    t = _Field("t", _times)
    n = _Field("n", lambda est: est._rows[:, N_COL].astype(np.int64))
    valid = _Field("valid", lambda est: est._rows[:, OUT_VALID] > 0)

    def __new__(cls, **fields):
        if fields:
            return Estimates(**fields)
        return object.__new__(cls)

    def __init__(self, **fields):  # only reached without fields (unpickling, copy): __new__ made the rest
        pass

    @classmethod
    def of(cls, rows: np.ndarray, ns: bool, settings: dict) -> "RowEstimates":
        """The estimates of rows (k, ROW), their times int64 ns (ns) or float seconds; settings: window, mode,
        window_samples, method."""
        est = object.__new__(cls)
        est.__dict__ = {**settings, "_rows": rows, "_ns": ns}
        return est


for _j, _name in enumerate(OUTPUTS):
    setattr(RowEstimates, _name, _block(_name, 3 * _j, 3))
