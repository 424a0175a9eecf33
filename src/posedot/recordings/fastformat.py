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
_SLACK = 16  # a number is written in fixed-size strokes, which may reach past its end

_OFF = 340
_P10 = np.array([float(f"1e{k}") for k in range(-_OFF, 310)])  # _P10[k + _OFF] = 10^k, correctly rounded
_PAIRS = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), np.uint8).copy()  # "00" to "99"


@njit(cache=True)
def _decimal(x):
    """(d, e): 10^9 <= d < 10^10 and x = d 10^(e-9) to ten digits, for finite x > 0."""
    _, binary = math.frexp(x)
    e = int(math.floor((binary - 1) * 0.30102999566398120))  # the decimal exponent, or one below it
    e += x >= _P10[_OFF + e + 1]
    scaled = x * _P10[_OFF + 9 - e] if e >= -290 else x * 1e300 * _P10[_OFF + 9 - e - 300]  # 10^(9-e) would overflow
    d = np.uint64(scaled + 0.5)  # a multiplication, not a division: at most one unit more in the tenth digit
    if d >= np.uint64(10_000_000_000):  # x rounds up to the next power of ten
        e += 1
        d = np.uint64(1_000_000_000)
    return d, e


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


@njit(cache=True)
def _put_floats(out, at, row, digits, pairs):
    """The row's numbers, each after a comma, as %.10g at out[at:]; returns the next position.

    One call per row, not per number: each call of a compiled function that takes arrays counts their references.
    """
    for x in row:
        out[at] = 44
        at += 1
        if x != x:
            out[at], out[at + 1], out[at + 2] = 110, 97, 110
            at += 3
            continue
        if x < 0 or (x == 0 and math.copysign(1.0, x) < 0):
            out[at] = 45
            at += 1
            x = -x
        if x == 0 or x == math.inf:
            if x == 0:
                out[at] = 48
                at += 1
            else:
                out[at], out[at + 1], out[at + 2] = 105, 110, 102
                at += 3
            continue
        d, e = _decimal(x)
        for k in range(8, -1, -2):
            r = d % np.uint64(100)
            d //= np.uint64(100)
            digits[k] = pairs[2 * r]
            digits[k + 1] = pairs[2 * r + 1]
        n = 10
        while n > 1 and digits[n - 1] == 48:
            n -= 1
        if 0 <= e < 10:  # ddd.ddd: the point after digit e, left out if nothing follows it
            for k in range(10):
                out[at + k + (k > e)] = digits[k]
            out[at + e + 1] = 46
            at += n + 1 if n > e + 1 else e + 1
        elif -4 <= e < 0:  # 0.000ddd
            for k in range(6):
                out[at + k] = 46 if k == 1 else 48
            at += 1 - e
            for k in range(10):
                out[at + k] = digits[k]
            at += n
        else:  # d.ddde+XX
            out[at] = digits[0]
            out[at + 1] = 46
            for k in range(1, 10):
                out[at + 1 + k] = digits[k]
            at += n + 1 if n > 1 else 1
            out[at] = 101
            out[at + 1] = 43 if e >= 0 else 45
            ae = abs(e)
            if ae < 10:
                out[at + 2] = 48
                at += 1
            at = _put_int(out, at + 2, ae)
    return at


@njit(cache=True, nogil=True)
def _rows(lead, lead_at, ints, floats, tail, tail_at, with_tail, out, pairs):
    """Row r: lead[lead_at[r]:lead_at[r+1] - 1], then its ints and floats, then (with_tail) its tail text,
    comma-separated, then a newline."""
    at = 0
    digits = np.empty(10, np.uint8)
    for r in range(floats.shape[0]):
        for k in range(lead_at[r], lead_at[r + 1] - 1):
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
        at = _put_floats(out, at, floats[r], digits, pairs)
        if with_tail:
            out[at] = 44
            at += 1
            for k in range(tail_at[r], tail_at[r + 1] - 1):
                out[at] = tail[k]
                at += 1
        out[at] = 10
        at += 1
    return at


def _texts(texts: list[str]):
    """Texts as one byte array, each ended by a newline, and where each starts: (bytes, at), len(at) = len(texts) + 1."""
    joined = "\n".join(texts).encode()  # one encode; the separators mark where each text ends
    if joined.count(b"\n") != max(len(texts) - 1, 0) or b"\r" in joined:  # a time text holding a line break (a quoted CSV field)
        joined = "\n".join(s.replace("\r", " ").replace("\n", " ") for s in texts).encode()
    data = np.frombuffer(joined, np.uint8)
    at = np.zeros(len(texts) + 1, np.int64)
    if texts:
        at[1:-1] = np.flatnonzero(data == 10) + 1
        at[-1] = len(data) + 1
    return np.append(data, np.uint8(10)), at


def format_rows(lead: list[str], ints: np.ndarray, floats: np.ndarray, tail: list[str] | None = None) -> bytes:
    """The CSV lines of rows: lead[r] as written, then ints[r] and floats[r] (%.10g), then tail[r] as written
    if given, comma-separated."""
    lead_bytes, lead_at = _texts(lead)
    tail_bytes, tail_at = _texts(tail if tail is not None else [])
    ints = np.ascontiguousarray(ints, np.int64)
    floats = np.ascontiguousarray(floats, np.float64)
    size = int(lead_at[-1]) + int(tail_at[-1]) + len(floats) * (2 + 21 * ints.shape[1] + (1 + _MAX_NUMBER) * floats.shape[1]) + _SLACK
    out = np.empty(size, np.uint8)
    end = _rows(lead_bytes, lead_at, ints, floats, tail_bytes, tail_at, tail is not None, out, _PAIRS)
    return out[:end].tobytes()


def format_rows_parallel(lead: list[str], ints: np.ndarray, floats: np.ndarray, pool, tail: list[str] | None = None) -> list:
    """format_rows in halves on a thread pool (the compiled loop releases the GIL): [future bytes, ...] in order."""
    half = (len(floats) + 1) // 2
    return [pool.submit(format_rows, lead[a:b], ints[a:b], floats[a:b], None if tail is None else tail[a:b])
            for a, b in ((0, half), (half, len(floats)))]
