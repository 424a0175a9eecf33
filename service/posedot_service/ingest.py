"""Input: the bounded queue in front of the worker, and decoded rows gathered into chunks."""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import zenoh


class InputQueue:
    """The bounded FIFO of input samples in front of the worker, fed from zenoh's channels.

    Subscribers receive into zenoh FIFO channels, so no Python runs on zenoh's
    threads: a callback thread would take the GIL for every sample, and the busy
    worker and it would hand it back and forth (up to the switch interval each
    time). The worker moves what the channels hold into this queue before each
    cycle: past `size` samples or `max_bytes` of payload waiting, "drop" drops
    the newest (counted) and "block" leaves them in zenoh's channel. A sample
    over `max_payload` bytes is dropped (counted) before anything reads it. A
    channel holds max(size, 4096) samples, so that a short stall of the worker
    does not push back with a small queue; when it is full, zenoh stops reading
    from the transport, whatever the policy.
    """

    def __init__(self, size: int, block: bool, max_bytes: int = 64 << 20, max_payload: int = 1 << 20):
        self._items: deque = deque()
        self.size, self._block = size, block
        self.max_bytes, self.max_payload = max_bytes, max_payload
        self.bytes = 0  # payload bytes waiting
        self.channel_size = max(size, 4096)
        self._inputs: list = []  # (kind, zenoh handler, encoding or None: the sample's own)
        self._first = 0  # the channel to take from first, rotating

    def __len__(self) -> int:
        return len(self._items)

    def add_input(self, kind: int, handler, encoding: str | None = None) -> None:
        self._inputs.append((kind, handler, encoding))

    def take(self, stamp_id) -> tuple[int, int, int]:
        """Moves what zenoh's channels hold into the queue: (samples taken, dropped as the queue was full, oversized).

        Each item is (kind, key, payload, encoding, arrival): arrival is the wall
        time this session stamped the sample with on receipt (timestamping on), else
        now. Samples of several channels are merged in arrival order, and the channel
        taken from first rotates, so that none starves the others. At most
        channel_size samples a call. A closed channel (its subscriber undeclared) is
        removed once empty.
        """
        items, taken, dropped, oversized, new, new_bytes = self._items, 0, 0, 0, [], 0
        inputs = self._inputs
        max_payload, byte_room = self.max_payload, self.max_bytes - self.bytes
        self._first = (self._first + 1) % max(1, len(inputs))
        sources = 0
        wall = time.time
        for entry in inputs[self._first :] + inputs[: self._first]:
            kind, handler, encoding = entry
            before = len(new)
            recv, add = handler.try_recv, new.append
            while taken < self.channel_size:
                full = len(items) + len(new) >= self.size or new_bytes >= byte_room
                if full and self._block:
                    break
                try:
                    sample = recv()
                except zenoh.ZError:  # undeclared, and empty
                    inputs.remove(entry)
                    break
                if sample is None:
                    break
                taken += 1
                if full:
                    dropped += 1
                    continue
                payload = sample.payload
                size = len(payload)
                if size > max_payload:
                    oversized += 1
                    continue
                new_bytes += size
                ts = sample.timestamp
                arrival = ts.get_time_as_ntp64().as_secs_f64() if ts is not None and ts.get_id() == stamp_id else wall()
                add((kind, str(sample.key_expr), payload.to_bytes(), encoding or str(sample.encoding), arrival))
            sources += len(new) > before
        if sources > 1:
            new.sort(key=lambda item: item[4])  # stable: a channel's own order is kept
        items.extend(new)
        self.bytes += new_bytes
        return taken, dropped, oversized

    def get_batch(self, max_bytes: int) -> list:
        """Items in arrival order, payloads up to about max_bytes."""
        items = self._items
        out, size = [], 0
        while items and size < max_bytes:
            item = items.popleft()
            out.append(item)
            size += len(item[2])
        self.bytes -= size
        return out


class Columns:
    """Decoded rows of one time type, gathered as lists, moved into a chunk of arrays in order."""

    def __init__(self):
        self.slots, self.t, self.p, self.q, self.valid = [], [], [], [], []

    def add(self, slot, t, p, q, valid) -> None:
        self.slots.append(slot)
        self.t.append(t)
        self.p.append(p)
        self.q.append(q)
        self.valid.append(valid)

    def move_to(self, chunks: list, ns: bool) -> None:
        if not self.slots:
            return
        chunks.append((
            np.array(self.slots, dtype=np.int64),
            np.array(self.t, dtype=np.int64 if ns else np.float64),
            np.array(self.p, dtype=np.float64).reshape(-1, 3),
            np.array(self.q, dtype=np.float64).reshape(-1, 4),
            np.array(self.valid, dtype=bool),
        ))
        self.__init__()
