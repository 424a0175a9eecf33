"""Compiled msgpack paths for the hot messages: frames and single poses in, state messages out.

parse_frame() reads the canonical frame message (see docs/protocol.md)
straight into arrays, and parse_poses() a batch of single-pose messages.
Anything they do not recognise, they decline rather than judge: the caller
then decodes with wire.decode_frame() or wire.decode_poses(), which own the
schema and its error messages. pack_rows() and pack_messages() fill the
fixed layout of wire._layout() for many rows at once.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

_DECLINED = 1  # any code but 0: hand the payload to the generic decoder


@intrinsic
def _as_f64(typingctx, bits):
    """The float64 whose IEEE bits are the uint64 given."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return types.float64(types.uint64), codegen


@intrinsic
def _as_f32(typingctx, bits):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float32))
    return types.float32(types.uint32), codegen


@intrinsic
def _store_be64(typingctx, arr, index, bits):
    """arr[index:index + 8] = the 8 bytes of bits, big-endian (one unaligned store)."""
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        ptr = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(64).as_pointer())
        builder.store(builder.bswap(args[2]), ptr, align=1)
        return context.get_dummy_value()
    return types.void(arr, types.intp, types.uint64), codegen


@njit(cache=True, inline="always")
def _u(buf, pos, size):
    v = np.uint64(0)
    for k in range(size):
        v = (v << np.uint64(8)) | np.uint64(buf[pos + k])
    return v


@njit(cache=True, inline="always")
def _signed(buf, pos, size):
    v = np.int64(_u(buf, pos, size))  # two's complement: a uint64 casts bit for bit
    if size < 8 and v >= np.int64(1) << (8 * size - 1):
        v -= np.int64(1) << (8 * size)
    return v


@njit(cache=True, inline="always")
def _length(buf, pos, fix_base, fix_mask, code16, code32):
    """(length, position after the header), or (-1, pos) when buf[pos] is not that kind."""
    if pos >= len(buf):
        return -1, pos
    c = buf[pos]
    if (c & ~fix_mask) == fix_base:
        return np.int64(c & fix_mask), pos + 1
    if c == code16 and pos + 3 <= len(buf):
        return np.int64(_u(buf, pos + 1, 2)), pos + 3
    if c == code32 and pos + 5 <= len(buf):
        return np.int64(_u(buf, pos + 1, 4)), pos + 5
    return -1, pos


@njit(cache=True, inline="always")
def _str(buf, pos):
    """(start, end) of a str's bytes and the position after it; start -1 if not a str."""
    if pos >= len(buf):
        return -1, -1, pos
    c = buf[pos]
    if c == 0xD9 and pos + 2 <= len(buf):
        n, pos = np.int64(buf[pos + 1]), pos + 2
    else:
        n, pos = _length(buf, pos, 0xA0, 0x1F, 0xDA, 0xDB)
        if n < 0:
            return -1, -1, pos
    if pos + n > len(buf):
        return -1, -1, pos
    return pos, pos + n, pos + n


_T, _T_NS, _BODIES, _P, _Q, _VALID = 1, 2, 3, 4, 5, 6


@njit(cache=True, inline="always")
def _key(buf, a, b):
    """Which of the schema's keys buf[a:b] spells (0: none of them)."""
    n = b - a
    c = buf[a] if n else 0
    if n == 1:
        return _T if c == 116 else _P if c == 112 else _Q if c == 113 else 0  # t p q
    if n == 4 and c == 116 and buf[a + 1] == 95 and buf[a + 2] == 110 and buf[a + 3] == 115:  # t_ns
        return _T_NS
    if n == 5 and c == 118 and buf[a + 1] == 97 and buf[a + 2] == 108 and buf[a + 3] == 105 and buf[a + 4] == 100:  # valid
        return _VALID
    if (n == 6 and c == 98 and buf[a + 1] == 111 and buf[a + 2] == 100 and buf[a + 3] == 105
            and buf[a + 4] == 101 and buf[a + 5] == 115):  # bodies
        return _BODIES
    return 0


@njit(cache=True, inline="always")
def _number(buf, pos):
    """(value, kind, position after): kind 0 float, 1 integer, -1 not a number (or no room)."""
    if pos >= len(buf):
        return 0.0, -1, pos
    c = buf[pos]
    n = len(buf)
    if c == 0xCB and pos + 9 <= n:
        return _as_f64(_u(buf, pos + 1, 8)), 0, pos + 9
    if c == 0xCA and pos + 5 <= n:
        return np.float64(_as_f32(np.uint32(_u(buf, pos + 1, 4)))), 0, pos + 5
    if c <= 0x7F:
        return np.float64(c), 1, pos + 1
    if c >= 0xE0:
        return np.float64(np.int64(c) - 256), 1, pos + 1
    if 0xCC <= c <= 0xCF:
        size = 1 << (c - 0xCC)
        if pos + 1 + size <= n:
            return np.float64(_u(buf, pos + 1, size)), 1, pos + 1 + size
    if 0xD0 <= c <= 0xD3:
        size = 1 << (c - 0xD0)
        if pos + 1 + size <= n:
            return np.float64(_signed(buf, pos + 1, size)), 1, pos + 1 + size
    return 0.0, -1, pos


@njit(cache=True, inline="always")
def _int64(buf, pos):
    """(value, ok, position after) of an integer that fits int64."""
    if pos >= len(buf):
        return 0, False, pos
    c = buf[pos]
    n = len(buf)
    if c <= 0x7F:
        return np.int64(c), True, pos + 1
    if c >= 0xE0:
        return np.int64(c) - 256, True, pos + 1
    if 0xCC <= c <= 0xCF:
        size = 1 << (c - 0xCC)
        if pos + 1 + size <= n:
            u = _u(buf, pos + 1, size)
            if u < np.uint64(1) << np.uint64(63):
                return np.int64(u), True, pos + 1 + size
    if 0xD0 <= c <= 0xD3:
        size = 1 << (c - 0xD0)
        if pos + 1 + size <= n:
            return _signed(buf, pos + 1, size), True, pos + 1 + size
    return 0, False, pos


@njit(cache=True, inline="always")
def _vector(buf, pos, out, i):
    """Reads an array of out.shape[1] numbers into out[i]; returns the position after, or -1."""
    n, pos = _length(buf, pos, 0x90, 0x0F, 0xDC, 0xDD)
    if n != out.shape[1]:
        return -1
    for k in range(n):
        v, kind, pos = _number(buf, pos)
        if kind < 0:
            return -1
        out[i, k] = v
    return pos


@njit(cache=True, inline="always")
def _time(buf, pos, key):
    """The value of a "t" or "t_ns" key: (position after or -1, ns, t_f, t_i)."""
    if key == _T:
        t_f, kind, pos = _number(buf, pos)
        return (pos if kind >= 0 else -1), False, t_f, np.int64(0)
    t_i, ok, pos = _int64(buf, pos)
    return (pos if ok else -1), True, 0.0, t_i


@njit(cache=True)
def _pose_map(buf, pos, fields, P, Q, i, with_time):
    """The entries of a pose map ({p, q, valid} and, with_time, t or t_ns) into P[i], Q[i].

    Returns (position after or -1, valid, has_t, ns, t_f, t_i). A dropout
    (valid false) gets the identity pose.
    """
    got_p = got_q = has_t = ns = False
    t_f = 0.0
    t_i = np.int64(0)
    flag = 2  # valid absent
    for _ in range(fields):
        a, b, pos = _str(buf, pos)
        if a < 0:
            return -1, False, False, False, 0.0, np.int64(0)
        key = _key(buf, a, b)
        if key == _P and not got_p:
            pos = _vector(buf, pos, P, i)
            got_p = True
        elif key == _Q and not got_q:
            pos = _vector(buf, pos, Q, i)
            got_q = True
        elif key == _VALID and flag == 2 and pos < len(buf) and (buf[pos] == 0xC2 or buf[pos] == 0xC3):
            flag = 1 if buf[pos] == 0xC3 else 0
            pos += 1
        elif with_time and (key == _T or key == _T_NS) and not has_t:  # both: the generic decoder decides
            has_t = True
            pos, ns, t_f, t_i = _time(buf, pos, key)
        else:
            return -1, False, False, False, 0.0, np.int64(0)
        if pos < 0:
            return -1, False, False, False, 0.0, np.int64(0)
    if flag == 0:
        P[i, :] = 0.0
        Q[i, :] = 0.0
        Q[i, 0] = 1.0
    elif not (got_p and got_q):
        return -1, False, False, False, 0.0, np.int64(0)
    return pos, flag != 0, has_t, ns, t_f, t_i


@njit(cache=True)
def _parse_frame(buf):
    empty = np.empty(0, np.uint8)
    none = (_DECLINED, False, 0.0, np.int64(0), 0, empty, np.empty((0, 3)), np.empty((0, 4)), np.empty(0, np.bool_))
    entries, pos = _length(buf, 0, 0x80, 0x0F, 0xDE, 0xDF)
    if entries < 0:
        return none
    has_t = False
    ns = False
    t_f = 0.0
    t_i = np.int64(0)
    n = -1
    names = empty
    P = np.empty((0, 3))
    Q = np.empty((0, 4))
    valid = np.empty(0, np.bool_)
    for _ in range(entries):
        a, b, pos = _str(buf, pos)
        if a < 0:
            return none
        key = _key(buf, a, b)
        if key == _T or key == _T_NS:
            if has_t:
                return none  # both t and t_ns: the generic decoder decides
            has_t = True
            pos, ns, t_f, t_i = _time(buf, pos, key)
            if pos < 0:
                return none
        elif key == _BODIES:
            if n >= 0:
                return none
            n, pos = _length(buf, pos, 0x80, 0x0F, 0xDE, 0xDF)
            if n < 0 or n > len(buf):
                return none
            names = np.empty(len(buf) + 2 * n, np.uint8)
            P = np.empty((n, 3))
            Q = np.empty((n, 4))
            valid = np.empty(n, np.bool_)
            w = 0
            for i in range(n):
                a, b, pos = _str(buf, pos)
                if a < 0 or b - a > 0xFFFF:
                    return none
                names[w] = (b - a) >> 8
                names[w + 1] = (b - a) & 0xFF
                for k in range(b - a):
                    names[w + 2 + k] = buf[a + k]
                w += 2 + b - a
                fields, pos = _length(buf, pos, 0x80, 0x0F, 0xDE, 0xDF)
                if fields < 0:
                    return none
                pos, valid[i], _, _, _, _ = _pose_map(buf, pos, fields, P, Q, i, False)
                if pos < 0:
                    return none
            names = names[:w].copy()
        else:
            return none
    if not has_t or n < 0 or pos != len(buf):
        return none
    return 0, ns, t_f, t_i, n, names, P, Q, valid


@njit(cache=True)
def _parse_poses(buf, bounds, ok, ns, t_f, t_i, P, Q, valid):
    for i in range(len(ok)):
        one = buf[bounds[i] : bounds[i + 1]]
        fields, pos = _length(one, 0, 0x80, 0x0F, 0xDE, 0xDF)
        ok[i] = False
        if fields < 0:
            continue
        pos, valid[i], has_t, ns[i], t_f[i], t_i[i] = _pose_map(one, pos, fields, P, Q, i, True)
        ok[i] = pos == len(one) and has_t


def parse_poses(payloads: list[bytes]):
    """Single-pose msgpack messages -> (ok, ns, t_f, t_i, P, Q, valid), one row each.

    Where ok is False, the message is not a plain {t or t_ns, p, q[, valid]}
    map (a batch, say, or a broken one): decode it the generic way. Rows with
    valid False hold the identity pose.
    """
    n = len(payloads)
    bounds = np.zeros(n + 1, np.int64)
    np.cumsum([len(x) for x in payloads], out=bounds[1:])
    out = (np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n), np.empty(n, np.int64),
           np.empty((n, 3)), np.empty((n, 4)), np.empty(n, np.bool_))
    _parse_poses(np.frombuffer(b"".join(payloads), np.uint8), bounds, *out)
    return out


def parse_frame(payload: bytes):
    """A msgpack frame message -> (t, names_key, P, Q, valid), or None to decode it the generic way.

    t is float seconds or int nanoseconds, as the frame carried it. names_key
    holds the body names in frame order, each after its 2-byte length: equal
    keys mean the same bodies in the same order. Rows with valid False hold
    the identity pose.
    """
    code, ns, t_f, t_i, _, names, P, Q, valid = _parse_frame(np.frombuffer(payload, dtype=np.uint8))
    if code != 0:
        return None
    return (int(t_i) if ns else float(t_f)), names.tobytes(), P, Q, valid


def split_names(names_key: bytes) -> list[str] | None:
    """The body names of a names_key; None if one is not valid UTF-8."""
    out, k = [], 0
    try:
        while k < len(names_key):
            size = (names_key[k] << 8) | names_key[k + 1]
            out.append(names_key[k + 2 : k + 2 + size].decode())
            k += 2 + size
    except UnicodeDecodeError:
        return None
    return out


@njit(cache=True)
def _pack_rows(template, f_off, i_off, valid_at, floats, ints, valid, out):
    m = out.shape[0]
    for r in range(m):
        _fill(out[r], 0, template, f_off, i_off, valid_at, floats[r], ints[r], valid[r])


@njit(cache=True, inline="always")
def _fill(out, at, template, f_off, i_off, valid_at, floats, ints, valid):
    """One message from the template at out[at:], its numbers written in place."""
    size = len(template)
    out[at : at + size] = template
    for k in range(len(f_off)):
        _store_be64(out, at + f_off[k], floats[k])
    for k in range(len(i_off)):
        _store_be64(out, at + i_off[k], np.uint64(ints[k]))
    out[at + valid_at] = 0xC3 if valid else 0xC2


@njit(cache=True)
def _pack_messages(template, f_off, i_off, valid_at, floats, ints, valid, order, slots, table, name_at, tail_at, flat, at):
    size = len(template)
    w = 0
    for r in order:
        b = slots[r]
        at[r, 0] = w
        a, n = name_at[b, 0], name_at[b, 1]
        flat[w : w + n] = table[a : a + n]
        w += n
        at[r, 1] = w
        _fill(flat, w, template, f_off, i_off, valid_at, floats[r], ints[r], valid[r])
        w += size
        a, n = tail_at[b, 0], tail_at[b, 1]
        flat[w : w + n] = table[a : a + n]
        w += n
        at[r, 2] = w


def pack_messages(template, f_off, i_off, valid_at, floats, ints, valid, order, slots, table, name_at, tail_at):
    """Like pack_rows, row r as name + message + tail of slots[r], rows in the given order, end to end.

    name_at[slot] and tail_at[slot] are (start, length) in table. Returns
    (flat bytes, at): row r's entry is flat[at[r, 0]:at[r, 2]] and its
    message flat[at[r, 1]:at[r, 2]]. Consecutive rows of order are adjacent,
    so that a frame state message is a header and one slice.
    """
    order = np.asarray(order, np.int64)
    slots = np.asarray(slots, np.int64)
    picked = slots[order]
    flat = np.empty(len(order) * len(template) + int(name_at[picked, 1].sum()) + int(tail_at[picked, 1].sum()), np.uint8)
    at = np.full((len(slots), 3), -1, np.int64)
    _pack_messages(template, np.asarray(f_off, np.int64), np.asarray(i_off, np.int64), valid_at,
                   np.ascontiguousarray(floats, np.float64).view(np.uint64), np.ascontiguousarray(ints, np.int64),
                   np.asarray(valid, np.bool_), order, slots, table, name_at, tail_at, flat, at)
    return flat, at


def pack_rows(template: np.ndarray, f_off: np.ndarray, i_off: np.ndarray, valid_at: int,
              floats: np.ndarray, ints: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(m, len(template)) bytes: the template with row r's numbers written big-endian at the offsets."""
    out = np.empty((len(floats), len(template)), np.uint8)
    _pack_rows(template, f_off.astype(np.int64), i_off.astype(np.int64), valid_at,
               np.ascontiguousarray(floats, np.float64).view(np.uint64), np.ascontiguousarray(ints, np.int64), np.asarray(valid, np.bool_), out)
    return out
