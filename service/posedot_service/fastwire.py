"""Compiled msgpack paths for the hot messages: frames and single poses in, state messages out.

parse_frame() reads the canonical frame message (see docs/protocol.md)
straight into arrays, and parse_poses() a batch of single-pose messages.
Anything they do not recognise, they decline rather than judge: the caller
then decodes with wire.decode_frame() or wire.decode_poses(), which own the
schema and its error messages. The packer of state messages is fastpack.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .msgbits import _BODIES, _DECLINED, _P, _Q, _SEQ, _T, _T_NS, _VALID, _int64, _key, _length, _str, _time, _vector


@njit(cache=True)
def _pose_map(buf, pos, fields, P, Q, i, with_time):
    """The entries of a pose map ({p, q, valid} and, with_time, t or t_ns and seq) into P[i], Q[i].

    Returns (position after or -1, valid, has_t, ns, t_f, t_i, seq: -1 if absent). A dropout
    (valid false) gets the identity pose.
    """
    got_p = got_q = has_t = ns = False
    t_f = 0.0
    t_i = np.int64(0)
    seq = np.int64(-1)
    flag = 2  # valid absent
    for _ in range(fields):
        a, b, pos = _str(buf, pos)
        if a < 0:
            return -1, False, False, False, 0.0, np.int64(0), seq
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
        elif with_time and key == _SEQ and seq < 0:
            seq, ok, pos = _int64(buf, pos)
            if not ok or seq < 0:
                return -1, False, False, False, 0.0, np.int64(0), np.int64(-1)
        else:
            return -1, False, False, False, 0.0, np.int64(0), seq
        if pos < 0:
            return -1, False, False, False, 0.0, np.int64(0), seq
    if flag == 0:
        P[i, :] = 0.0
        Q[i, :] = 0.0
        Q[i, 0] = 1.0
    elif not (got_p and got_q):
        return -1, False, False, False, 0.0, np.int64(0), seq
    return pos, flag != 0, has_t, ns, t_f, t_i, seq


@njit(cache=True)
def _parse_frame(buf):
    empty = np.empty(0, np.uint8)
    none = (_DECLINED, False, 0.0, np.int64(0), 0, empty, np.empty((0, 3)), np.empty((0, 4)), np.empty(0, np.bool_), np.int64(-1))
    entries, pos = _length(buf, 0, 0x80, 0x0F, 0xDE, 0xDF)
    if entries < 0:
        return none
    has_t = False
    ns = False
    t_f = 0.0
    t_i = np.int64(0)
    seq = np.int64(-1)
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
        elif key == _SEQ and seq < 0:
            seq, ok, pos = _int64(buf, pos)
            if not ok or seq < 0:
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
                pos, valid[i], _, _, _, _, _ = _pose_map(buf, pos, fields, P, Q, i, False)
                if pos < 0:
                    return none
            names = names[:w].copy()
        else:
            return none
    if not has_t or n < 0 or pos != len(buf):
        return none
    return 0, ns, t_f, t_i, n, names, P, Q, valid, seq


@njit(cache=True)
def _parse_poses(buf, bounds, ok, ns, t_f, t_i, P, Q, valid, seq):
    for i in range(len(ok)):
        one = buf[bounds[i] : bounds[i + 1]]
        fields, pos = _length(one, 0, 0x80, 0x0F, 0xDE, 0xDF)
        ok[i] = False
        if fields < 0:
            continue
        pos, valid[i], has_t, ns[i], t_f[i], t_i[i], seq[i] = _pose_map(one, pos, fields, P, Q, i, True)
        ok[i] = pos == len(one) and has_t


def parse_poses(payloads: list[bytes]):
    """Single-pose msgpack messages -> (ok, ns, t_f, t_i, P, Q, valid, seq), one row each (seq -1: none sent).

    Where ok is False, the message is not a plain {t or t_ns, p, q[, valid][, seq]}
    map (a batch, say, or a broken one): decode it the generic way. Rows with
    valid False hold the identity pose.
    """
    n = len(payloads)
    bounds = np.zeros(n + 1, np.int64)
    np.cumsum([len(x) for x in payloads], out=bounds[1:])
    out = (np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n), np.empty(n, np.int64),
           np.empty((n, 3)), np.empty((n, 4)), np.empty(n, np.bool_), np.empty(n, np.int64))
    _parse_poses(np.frombuffer(b"".join(payloads), np.uint8), bounds, *out)
    return out


def parse_frame(payload: bytes):
    """A msgpack frame message -> (t, names_key, P, Q, valid, seq), or None to decode it the generic way.

    t is float seconds or int nanoseconds, as the frame carried it. names_key
    holds the body names in frame order, each after its 2-byte length: equal
    keys mean the same bodies in the same order. Rows with valid False hold
    the identity pose. seq is the frame's, -1 if it has none.
    """
    code, ns, t_f, t_i, _, names, P, Q, valid, seq = _parse_frame(np.frombuffer(payload, dtype=np.uint8))
    if code != 0:
        return None
    return (int(t_i) if ns else float(t_f)), names.tobytes(), P, Q, valid, int(seq)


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
