"""Compiled msgpack out: state messages in the fixed layout of wire._layout(), many rows at once.

pack_rows() fills the template per row; pack_messages() writes each row as its body's name,
message and tail, end to end, so that a frame state message is a header and one slice.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .msgbits import _store_be64, copy_bytes


@njit(cache=True)
def _pack_rows(template, f_off, i_off, valid_at, floats, ints, valid, out):
    m = out.shape[0]
    for r in range(m):
        _fill(out[r], 0, template, f_off, i_off, valid_at, floats[r], ints[r], valid[r])


@njit(cache=True, inline="always")
def _fill(out, at, template, f_off, i_off, valid_at, floats, ints, valid):
    """One message from the template at out[at:], its numbers written in place."""
    size = len(template)
    copy_bytes(out, at, template, 0, size)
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
        copy_bytes(flat, w, table, a, n)
        w += n
        at[r, 1] = w
        _fill(flat, w, template, f_off, i_off, valid_at, floats[r], ints[r], valid[r])
        w += size
        a, n = tail_at[b, 0], tail_at[b, 1]
        copy_bytes(flat, w, table, a, n)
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
