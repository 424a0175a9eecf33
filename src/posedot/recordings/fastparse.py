"""A compiled pass over a plain CSV's bytes: the numbers of the columns asked for, each correctly rounded.

It takes only what it can read exactly as Python's float() and int() would:
[+-]digits[.digits][e[+-]digits] with spaces or tabs around, and nan as a
missing value. Short decimals are converted exactly (Clinger's fast path: an
integer below 2^53 times or over a power of ten up to 10^22, one rounding);
any other is handed to the C library's strtod, which also rounds correctly.
Anything else (quotes, a wrong field count, a lone CR, text, inf, an integer
time beyond int64) stops the pass and names the line, so that the
line-numbered reader can say what is wrong there.
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit, types

IGNORED, TIME = -1, -2  # roles of a field; a role >= 0 is the value column it fills

# the C library's strtod(const char *, char **), bound by name so that the kernels can be cached; pointers as intp
_strtod = types.ExternalFunction("strtod", types.float64(types.intp, types.intp))

_POW10 = np.array([float(f"1e{k}") for k in range(23)])  # exact doubles
_EXACT = 2**53
_INT64_MAX = 2**63 - 1


@njit(cache=True, nogil=True, inline="always")
def _is_digit(c):
    return 48 <= c <= 57


@njit(cache=True, nogil=True, inline="always")
def _is_nan_text(buf, a, b):
    """nan, -nan or +nan in any case: a missing value, as the line-numbered reader takes it."""
    if b - a == 4 and (buf[a] == 43 or buf[a] == 45):
        a += 1
    return b - a == 3 and buf[a] | 32 == 110 and buf[a + 1] | 32 == 97 and buf[a + 2] | 32 == 110


@njit(cache=True, nogil=True, inline="always")
def _mantissa(buf, i, b, m, digits, fraction):
    """The digits at buf[i:] into m, up to 19 significant ones: (next i, m, digits, change of the decimal exponent,
    exact: no nonzero digit dropped, seen: any digit). In the fraction each kept digit lowers the exponent."""
    e10, exact, seen = 0, True, False
    while i < b and _is_digit(buf[i]):
        seen = True
        d = buf[i] - 48
        if digits < 19:
            if m > 0 or d > 0:
                m = m * np.uint64(10) + np.uint64(d)
                digits += 1
            if fraction:
                e10 -= 1
        else:
            if not fraction:
                e10 += 1
            exact = exact and d == 0
        i += 1
    return i, m, digits, e10, exact, seen


@njit(cache=True, nogil=True, inline="always")
def _number(buf, a, b, pow10, end_slot):
    """The float in buf[a:b] (trimmed) and True, or (0.0, False) if it is not one float() reads alike."""
    i = a
    neg = buf[i] == 45
    if buf[i] == 43 or buf[i] == 45:
        i += 1
    i, m, digits, e10, exact, seen = _mantissa(buf, i, b, np.uint64(0), 0, False)
    if i < b and buf[i] == 46:
        i, m, digits, shift, exact_f, seen_f = _mantissa(buf, i + 1, b, m, digits, True)
        e10, exact, seen = e10 + shift, exact and exact_f, seen or seen_f
    if not seen:
        return 0.0, False
    if i < b and (buf[i] | 32) == 101:
        i += 1
        eneg = i < b and buf[i] == 45
        if i < b and (buf[i] == 43 or buf[i] == 45):
            i += 1
        if i == b:
            return 0.0, False
        ex = 0
        while i < b and _is_digit(buf[i]):
            ex = min(ex * 10 + (buf[i] - 48), 100_000)
            i += 1
        e10 += -ex if eneg else ex
    if i != b:
        return 0.0, False
    if m == 0:
        return -0.0 if neg else 0.0, True
    if exact and m <= _EXACT and -22 <= e10 <= 22:
        v = float(m) * pow10[e10] if e10 >= 0 else float(m) / pow10[-e10]
        return -v if neg else v, True
    return _strtod(buf.ctypes.data + a, end_slot.ctypes.data), True  # from the sign on


@njit(cache=True, nogil=True)
def _integer(buf, a, b):
    """The int64 in buf[a:b] (trimmed) and True, or (0, False)."""
    i = a
    neg = buf[i] == 45
    if buf[i] == 43 or buf[i] == 45:
        i += 1
    if i == b or b - i > 19:
        return 0, False
    m = np.uint64(0)
    while i < b:
        if not _is_digit(buf[i]):
            return 0, False
        m = m * np.uint64(10) + np.uint64(buf[i] - 48)
        i += 1
    if m > np.uint64(_INT64_MAX) + np.uint64(neg):
        return 0, False
    return (-np.int64(m - np.uint64(1)) - 1 if neg and m > 0 else np.int64(m)), True


@njit(cache=True, nogil=True, inline="always")
def _field(buf, i, hi):
    """(a, b, next, separator) of the field at buf[i:]: its trimmed bounds, where the next one starts, and
    44 after a comma, 10 at a line's end, or -1 at what this pass does not take (a quote, a lone CR)."""
    while i < hi and (buf[i] == 32 or buf[i] == 9):
        i += 1
    a = i
    while i < hi and buf[i] != 44 and buf[i] != 10 and buf[i] != 13 and buf[i] != 34:
        i += 1
    b = i
    while b > a and (buf[b - 1] == 32 or buf[b - 1] == 9):
        b -= 1
    if i == hi:
        return a, b, i, 10
    sep = buf[i]
    if sep == 13:
        if i + 1 == hi or buf[i + 1] != 10:
            return a, b, i, -1
        return a, b, i + 2, 10
    return a, b, i + 1, sep if sep != 34 else -1


@njit(cache=True, nogil=True)
def parse(buf, lo, hi, first_line, roles, ns, values, t_float, t_int, t_text, lines, pow10):
    """The rows of buf[lo:hi] into values, the times and their text ('\\n'-joined into t_text), and line numbers.

    Returns (rows, bytes of t_text, 0), or (rows so far, 0, line number) at the first line this pass cannot take.
    """
    end_slot = np.zeros(1, np.int64)
    n, at, line, width, i = 0, 0, first_line - 1, len(roles), lo
    while i < hi:
        line += 1
        if buf[i] == 10 or (buf[i] == 13 and i + 1 < hi and buf[i + 1] == 10):  # a blank line: skipped, as csv skips it
            i += 1 if buf[i] == 10 else 2
            continue
        for f in range(width):
            a, b, i, sep = _field(buf, i, hi)
            if sep == -1 or (sep == 44) == (f == width - 1):
                return n, 0, line  # a quote, a lone CR, too few or too many fields
            role = roles[f]
            if role == TIME:
                if a == b:
                    return n, 0, line
                if ns:
                    whole, ok = _integer(buf, a, b)
                    t_int[n] = whole
                else:
                    x, ok = _number(buf, a, b, pow10, end_slot)
                    t_float[n] = x
                if not ok:
                    return n, 0, line
                if n > 0:
                    t_text[at] = 10
                    at += 1
                t_text[at : at + b - a] = buf[a:b]
                at += b - a
            elif role >= 0:
                x, ok = (np.nan, True) if a == b or _is_nan_text(buf, a, b) else _number(buf, a, b, pow10, end_slot)
                values[n, role] = x
                if not ok:
                    return n, 0, line
        lines[n] = line
        n += 1
    return n, at, 0


def _part(buf, lo, hi, first_line, roles, ns, ncols):
    """parse of buf[lo:hi] into arrays of its own: (values, t, t_text, lines), or None."""
    rows = (hi - lo) // len(roles) + 1  # a row holds at least a byte per field
    values = np.empty((rows, ncols), np.float64)
    t_float = np.empty(0 if ns else rows, np.float64)
    t_int = np.empty(rows if ns else 0, np.int64)
    t_text = np.empty(hi - lo, np.uint8)
    lines = np.empty(rows, np.int64)
    n, length, stop = parse(buf, lo, hi, first_line, roles, ns, values, t_float, t_int, t_text, lines, _POW10)
    if stop:
        return None
    t = t_int[:n] if ns else t_float[:n]
    return values[:n], t, t_text[:length].tobytes().decode("ascii").split("\n") if n else [], lines[:n]


def columns(fh, roles: list[int], ns: bool, ncols: int, pool=None):
    """(values, t, t_text, lines) of the rest of a binary file after its header line, or None where parse stops.

    With a thread pool, the two halves are parsed at once (the pass releases the GIL).
    """
    size = os.fstat(fh.fileno()).st_size - fh.tell()
    buf = np.zeros(size + 1, np.uint8)  # a NUL after the end: strtod stops there
    size = fh.readinto(memoryview(buf)[:size])
    roles = np.asarray(roles, np.int64)
    cut = size
    if pool is not None and size > 1 << 20:
        after = np.flatnonzero(buf[size // 2 : size // 2 + (1 << 16)] == 10)
        cut = size // 2 + int(after[0]) + 1 if len(after) else size
    if cut == size:
        parts = [_part(buf, 0, size, 2, roles, ns, ncols)]
    else:
        first_line = 2 + int(np.count_nonzero(buf[:cut] == 10))
        futures = [pool.submit(_part, buf, 0, cut, 2, roles, ns, ncols), pool.submit(_part, buf, cut, size, first_line, roles, ns, ncols)]
        parts = [f.result() for f in futures]
    if any(p is None for p in parts) or not sum(len(p[3]) for p in parts):
        return None
    if len(parts) == 1:
        return parts[0]
    (v1, t1, s1, l1), (v2, t2, s2, l2) = parts
    return np.concatenate([v1, v2]), np.concatenate([t1, t2]), s1 + s2, np.concatenate([l1, l2])
