"""A streamed sample's checks, in the order StreamingEstimator makes them, and the rejection codes they give."""

from __future__ import annotations

import numpy as np
from numba import njit

from .validation import TIME_LIMIT, problem_message, time_range_message

#: rejection codes of push(): index into REASONS
REASONS = ("", "nonfinite_time", "non_increasing_time", "nonfinite_position", "nonfinite_quaternion", "zero_quaternion",
           "non_unit_quaternion", "time_out_of_range")
_OK, _NONFINITE_T, _NOT_INCREASING, _NONFINITE_P, _NONFINITE_Q, _ZERO_Q, _FAR_Q, _TIME_RANGE = range(8)


def rejection(code: int, t, p, q_wxyz) -> tuple[str, str]:
    """(reason, message) of a rejection code of push(), for the pose (t, p, q) it refused."""
    reason = REASONS[code]
    if reason == "non_increasing_time":
        return reason, f"timestamp {t} does not increase on the previous pose"
    if reason == "nonfinite_time":
        return reason, f"timestamp {t} is not finite"
    if reason == "time_out_of_range":
        return reason, time_range_message(t)
    q = np.asarray(q_wxyz, dtype=float)
    return reason, problem_message(reason, p, q, float(np.sqrt(q @ q)))


@njit(cache=True, inline="always")  # called per sample: a compiled call's refcounting would cost more than the checks
def sample_problem(key, has_last, last_key, p, q, tol) -> int:
    """The rejection code of one sample (0: none), the checks of StreamingEstimator in its order."""
    if key - key != 0:  # NaN or inf (never for int ns)
        return _NONFINITE_T
    if not -TIME_LIMIT <= key <= TIME_LIMIT:
        return _TIME_RANGE
    if has_last and not key > last_key:
        return _NOT_INCREASING
    if not (np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])):
        return _NONFINITE_P
    if not (np.isfinite(q[0]) and np.isfinite(q[1]) and np.isfinite(q[2]) and np.isfinite(q[3])):
        return _NONFINITE_Q
    nn = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if nn == 0:
        return _ZERO_Q
    if not abs(nn - 1.0) <= tol:
        return _FAR_Q
    return _OK
