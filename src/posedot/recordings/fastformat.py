"""Compiled CSV text for the estimates: rows of numbers as `%.10g` would write them, at C speed.

Python's formatting costs ~0.2 µs a number, 7 s for a million rows of 33. This
writes the same ten significant digits (the last one can differ by one unit
from printf's correctly rounded choice, a relative 1e-10: below what ten digits
claim) with the same shapes: fixed notation for exponents -4 to 9, else
d.ddde±XX; nan, inf, -inf; trailing zeros dropped.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_MAX_NUMBER = 17  # bytes of the longest number: -d.ddddddddde-308


@njit(cache=True)
def _put_int(out, at, v):
    """Writes the decimal digits of v >= 0 at out[at:]; returns the next position."""
    if v == 0:
        out[at] = 48
        return at + 1
    n = 0
    tmp = v
    while tmp > 0:
        tmp //= 10
        n += 1
    for k in range(n - 1, -1, -1):
        out[at + k] = 48 + v % 10
        v //= 10
    return at + n


_POW10 = np.array([float(f"1e{k}") for k in range(0, 309)])  # correctly rounded 10^k


@njit(cache=True)
def _ten_digits(x, e, pow10):
    """round(x / 10^(e-9)) for x > 0: x's first ten digits as an integer, scaled without overflow."""
    if e < -290:  # 10^(9-e) would overflow: bring x up first
        x = x * 1e300
        e = e + 300
    return int(round(x / pow10[e - 9])) if e >= 9 else int(round(x * pow10[9 - e]))


@njit(cache=True)
def _put_g10(out, at, x, digits, pow10):
    """x as %.10g at out[at:] (digits: scratch for ten); returns the next position."""
    if math.isnan(x):
        out[at], out[at + 1], out[at + 2] = 110, 97, 110
        return at + 3
    if x < 0 or (x == 0 and math.copysign(1.0, x) < 0):
        out[at] = 45
        at += 1
        x = -x
    if math.isinf(x):
        out[at], out[at + 1], out[at + 2] = 105, 110, 102
        return at + 3
    if x == 0:
        out[at] = 48
        return at + 1
    _, binary = math.frexp(x)  # x = m 2^binary, 0.5 <= m < 1: the decimal exponent to within one
    e = int(math.floor((binary - 1) * 0.30102999566398120))
    d = _ten_digits(x, e, pow10)
    if d >= 10_000_000_000:
        e += 1
        d = _ten_digits(x, e, pow10)
    elif d < 1_000_000_000:
        e -= 1
        d = _ten_digits(x, e, pow10)
    u = np.uint64(d)  # unsigned: // and % without Python's sign rules
    ten = np.uint64(10)
    for k in range(9, -1, -1):
        digits[k] = np.uint8(48) + np.uint8(u % ten)
        u //= ten
    n = 10
    while n > 1 and digits[n - 1] == 48:
        n -= 1
    if -4 <= e < 10:
        if e >= 0:
            for k in range(e + 1):
                out[at] = digits[k] if k < n else 48
                at += 1
            if n > e + 1:
                out[at] = 46
                at += 1
                for k in range(e + 1, n):
                    out[at] = digits[k]
                    at += 1
        else:
            out[at], out[at + 1] = 48, 46
            at += 2
            for _ in range(-e - 1):
                out[at] = 48
                at += 1
            for k in range(n):
                out[at] = digits[k]
                at += 1
        return at
    out[at] = digits[0]
    at += 1
    if n > 1:
        out[at] = 46
        at += 1
        for k in range(1, n):
            out[at] = digits[k]
            at += 1
    out[at] = 101
    out[at + 1] = 43 if e >= 0 else 45
    at += 2
    if abs(e) < 10:
        out[at] = 48
        at += 1
    return _put_int(out, at, abs(e))


@njit(cache=True, nogil=True)
def _rows(lead, lead_at, ints, floats, out, pow10):
    """Row r: lead[lead_at[r]:lead_at[r+1] - 1], then its ints and floats, comma-separated, then a newline."""
    at = 0
    digits = np.empty(10, np.uint8)
    for r in range(floats.shape[0]):
        for k in range(lead_at[r], lead_at[r + 1] - 1):  # each lead ends in a newline, not copied
            out[at] = lead[k]
            at += 1
        for k in range(ints.shape[1]):
            out[at] = 44
            v = ints[r, k]
            if v < 0:
                out[at + 1] = 45
                at = _put_int(out, at + 2, -v)
            else:
                at = _put_int(out, at + 1, v)
        for k in range(floats.shape[1]):
            out[at] = 44
            at = _put_g10(out, at + 1, floats[r, k], digits, pow10)
        out[at] = 10
        at += 1
    return at


def format_rows(lead: list[str], ints: np.ndarray, floats: np.ndarray) -> bytes:
    """The CSV lines of rows: lead[r] as written, then ints[r] and floats[r] (%.10g), comma-separated."""
    joined = "\n".join(lead).encode()  # one encode; the separators mark where each lead ends
    if joined.count(b"\n") != max(len(lead) - 1, 0) or b"\r" in joined:  # a time text holding a line break (a quoted CSV field)
        joined = "\n".join(s.replace("\r", " ").replace("\n", " ") for s in lead).encode()
    lead_bytes = np.frombuffer(joined, np.uint8)
    lead_at = np.zeros(len(lead) + 1, np.int64)
    if lead:
        lead_at[1:-1] = np.flatnonzero(lead_bytes == 10) + 1
        lead_at[-1] = len(lead_bytes) + 1
    lead_bytes = np.append(lead_bytes, np.uint8(10))
    ints = np.ascontiguousarray(ints, np.int64)
    floats = np.ascontiguousarray(floats, np.float64)
    size = int(lead_at[-1]) + len(floats) * (1 + 21 * ints.shape[1] + (1 + _MAX_NUMBER) * floats.shape[1])
    out = np.empty(size, np.uint8)
    end = _rows(lead_bytes, lead_at, ints, floats, out, _POW10)
    return out[:end].tobytes()


def format_rows_parallel(lead: list[str], ints: np.ndarray, floats: np.ndarray, pool) -> list:
    """format_rows in halves on a thread pool (the compiled loop releases the GIL): [future bytes, ...] in order."""
    half = (len(floats) + 1) // 2
    return [pool.submit(format_rows, lead[a:b], ints[a:b], floats[a:b]) for a, b in ((0, half), (half, len(floats)))]
