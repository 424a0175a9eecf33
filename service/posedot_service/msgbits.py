"""msgpack's bytes read and written by compiled code: big-endian numbers, lengths, strings and keys.

The pieces fastwire's readers and fastpack's packer are made of; each returns the
position after what it read, or a negative one when the bytes are not what it expects.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

import posedot  # noqa: F401 - first: it keys numba's cache on the sources (posedot.kernel_cache)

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


@intrinsic
def _copy_bytes(typingctx, dst, dst_at, src, src_at, count):
    """dst[dst_at:dst_at + count] = src[src_at:src_at + count] of two uint8 arrays that do not overlap: one memcpy
    (numba's slice assignment copies element by element: ~0.4 ns a byte, most of a packed state message's cost)."""
    def codegen(context, builder, signature, args):
        d = context.make_array(signature.args[0])(context, builder, args[0]).data
        s = context.make_array(signature.args[2])(context, builder, args[2]).data
        cgutils.raw_memcpy(builder, builder.gep(d, [args[1]]), builder.gep(s, [args[3]]), args[4], 1)
        return context.get_dummy_value()
    return types.void(dst, types.intp, src, types.intp, types.intp), codegen


@njit(cache=True, inline="always")
def copy_bytes(dst, dst_at, src, src_at, count):
    """_copy_bytes within both arrays' bounds, or IndexError: a raw memcpy must never write past them."""
    if count < 0 or dst_at < 0 or src_at < 0 or dst_at + count > len(dst) or src_at + count > len(src):
        raise IndexError("copy_bytes: a range past its array")
    _copy_bytes(dst, dst_at, src, src_at, count)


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


_T, _T_NS, _BODIES, _P, _Q, _VALID, _SEQ = 1, 2, 3, 4, 5, 6, 7


@njit(cache=True, inline="always")
def _key(buf, a, b):
    """Which of the schema's keys buf[a:b] spells (0: none of them)."""
    n = b - a
    c = buf[a] if n else 0
    if n == 1:
        return _T if c == 116 else _P if c == 112 else _Q if c == 113 else 0  # t p q
    if n == 3 and c == 115 and buf[a + 1] == 101 and buf[a + 2] == 113:  # seq
        return _SEQ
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
