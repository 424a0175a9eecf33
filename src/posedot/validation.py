"""Input checks shared by the batch and streaming estimators."""

from __future__ import annotations

import numpy as np
from numba import njit

from .errors import InvalidPose
from .timebase import as_keys

#: Quaternions whose norm is within this of 1 are normalised; others are rejected.
QUAT_NORM_TOLERANCE = 0.01
QUAT_ORDERS = ("wxyz", "xyzw")


#: |t| at most 2^62 in the keys' units (±146 years about the epoch in int ns): differences of two
#: times and the local frames then never overflow int64. Float seconds that large are refused too.
TIME_LIMIT = 2**62


def time_range_message(t) -> str:
    return f"timestamp {t} is outside ±2^62 (int ns: ±146 years about the epoch), where time differences could overflow"


def check_quat_order(quat_order: str) -> None:
    if quat_order not in QUAT_ORDERS:
        raise ValueError(f"quat_order must be 'wxyz' or 'xyzw', not {quat_order!r}")


def to_wxyz(q, quat_order: str) -> np.ndarray:
    """Quaternions (..., 4) in posedot's [w, x, y, z], from quat_order's: the one place the order is turned.

    xyzw gives a new array; wxyz returns q as it is.
    """
    check_quat_order(quat_order)
    return np.asarray(q)[..., [3, 0, 1, 2]] if quat_order == "xyzw" else q


def finite_number(v) -> bool:
    """v is a finite real number (a bool is not one), as the settings of windows and the smoother take."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))


def check_arrays(t, p, q, quat_order: str = "wxyz", present=None):
    """Validate a pose sequence; return (keys, p, q as unit wxyz, present mask).

    ``present`` marks the samples that carry a pose; the others are dropouts,
    whose p and q are ignored (they may be NaN). Raises InvalidPose naming the
    first offending sample.
    """
    check_quat_order(quat_order)
    t = np.asarray(t)
    if t.ndim != 1:
        raise InvalidPose("shape", f"t must be one-dimensional, got shape {t.shape}")
    n = len(t)
    if not (np.issubdtype(t.dtype, np.integer) or np.issubdtype(t.dtype, np.floating)):
        raise InvalidPose("time_type", f"t must be float seconds or integer nanoseconds, got dtype {t.dtype}")
    try:
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidPose("type", f"p and q must be numeric arrays ({exc})") from None
    if p.shape != (n, 3):
        raise InvalidPose("shape", f"p must have shape ({n}, 3) to match t, got {p.shape}")
    if q.shape != (n, 4):
        raise InvalidPose("shape", f"q must have shape ({n}, 4) to match t, got {q.shape}")
    if present is None:
        present = np.ones(n, dtype=bool)
    else:
        present = np.asarray(present, dtype=bool)
        if present.shape != (n,):
            raise InvalidPose("shape", f"valid must have shape ({n},), got {present.shape}")
    keys = as_keys(t)
    q = to_wxyz(q, quat_order)
    unit_q = np.empty_like(q)
    if _all_good(keys, p, q, present, QUAT_NORM_TOLERANCE, unit_q):
        return keys, p, unit_q, present
    # something is wrong: find the first offending sample and say what
    if not np.issubdtype(keys.dtype, np.integer):
        bad = ~np.isfinite(keys)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InvalidPose("nonfinite_time", f"timestamp {keys[i]} is not finite", index=i, t=t[i].item())
    bad = np.flatnonzero((keys < -TIME_LIMIT) | (keys > TIME_LIMIT))
    if len(bad):
        i = int(bad[0])
        raise InvalidPose("time_out_of_range", time_range_message(t[i].item()), index=i, t=t[i].item())
    if n > 1:
        bad = np.flatnonzero(np.diff(keys) <= 0)
        if len(bad):
            i = int(bad[0]) + 1
            raise InvalidPose(
                "non_increasing_time",
                f"timestamp {t[i]} does not increase on the previous one ({t[i - 1]})",
                index=i,
                t=t[i].item(),
            )
    reason, norm = pose_problems(p, q, present)
    bad = np.flatnonzero(reason != "")
    if len(bad):
        i = int(bad[0])
        raise InvalidPose(str(reason[i]), problem_message(str(reason[i]), p[i], q[i], norm[i]), index=i, t=t[i].item())
    return keys, p, q / norm[:, None], present


@njit(cache=True)
def _all_good(keys, p, q, present, tol, unit_q):
    """True when times increase and every present pose is finite with a near-unit quaternion.

    Writes the normalised quaternions (identity for dropouts) to unit_q. One
    pass: the fast path of check_arrays.
    """
    n = len(keys)
    for i in range(n):
        if i > 0 and not keys[i] > keys[i - 1]:  # also catches NaN
            return False
        if keys[i] - keys[i] != 0 or not -TIME_LIMIT <= keys[i] <= TIME_LIMIT:  # inf (float), or near int64's ends
            return False
        if not present[i]:
            unit_q[i, 0] = 1.0
            unit_q[i, 1] = unit_q[i, 2] = unit_q[i, 3] = 0.0
            continue
        if not (np.isfinite(p[i, 0]) and np.isfinite(p[i, 1]) and np.isfinite(p[i, 2])):
            return False
        nn = q[i, 0] * q[i, 0] + q[i, 1] * q[i, 1] + q[i, 2] * q[i, 2] + q[i, 3] * q[i, 3]
        norm = np.sqrt(nn)
        if not abs(norm - 1.0) <= tol:  # also catches NaN and inf
            return False
        for c in range(4):
            unit_q[i, c] = q[i, c] / norm
    if n == 1 and keys[0] != keys[0]:
        return False
    return True


def pose_problems(p: np.ndarray, q: np.ndarray, present: np.ndarray):
    """Per-sample problem codes ('' for none) of poses marked present, and the quaternion norms."""
    norm = np.sqrt(np.einsum("ij,ij->i", q, q))
    reason = np.full(len(p), "", dtype=object)
    far = ~(np.abs(norm - 1.0) <= QUAT_NORM_TOLERANCE)  # NaN counts as far
    if (far & present).any() or not np.isfinite(p[present]).all():
        checks = [
            ("non_unit_quaternion", far),
            ("zero_quaternion", norm == 0),
            ("nonfinite_quaternion", ~np.isfinite(q).all(axis=1)),
            ("nonfinite_position", ~np.isfinite(p).all(axis=1)),
        ]
        for code, bad in checks:  # later checks take precedence
            reason[bad & present] = code
    norm[~present] = 1.0
    return reason, norm


def problem_message(reason: str, p, q, norm) -> str:
    return {
        "nonfinite_position": lambda: f"position {np.asarray(p).tolist()} is not finite",
        "nonfinite_quaternion": lambda: f"quaternion {np.asarray(q).tolist()} is not finite",
        "zero_quaternion": lambda: "quaternion is zero",
        "non_unit_quaternion": lambda: f"quaternion norm {norm:.6g} is not within {QUAT_NORM_TOLERANCE} of 1",
    }[reason]()
