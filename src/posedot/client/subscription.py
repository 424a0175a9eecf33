"""Live states: a callback on zenoh's thread, or an iterator fed by one."""

from __future__ import annotations

import logging
import queue
import threading

import zenoh

from .records import State, decode

log = logging.getLogger("posedot.client")


class Subscription:
    """A subscriber to `<prefix>/<body>/state` that calls back with a State; close() (or leaving a with block) stops it.

    A message that does not decode is counted in `undecodable`; an exception from the callback
    is logged and counted in `callback_errors`: neither stops the subscription.
    """

    def __init__(self, session: zenoh.Session, key: str, callback):
        self.key, self.callback = key, callback
        self.received = self.undecodable = self.callback_errors = 0
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            state = State.from_message(decode(sample.payload.to_bytes(), str(sample.encoding)))
        except ValueError:
            self.undecodable += 1
            return
        self.received += 1
        try:
            self.callback(state)
        except Exception:  # noqa: BLE001 - a consumer's bug must not end the subscription
            self.callback_errors += 1
            log.exception("posedot client: the callback for %s raised", self.key)

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Stream:
    """Iterates over live states as they arrive; next() waits for one (timeout: `get(timeout)` returns None instead).

    States that arrive while maxsize are waiting unread are dropped and counted in `dropped`.
    """

    _CLOSED = object()

    def __init__(self, session: zenoh.Session, key: str, maxsize: int):
        self._queue: queue.Queue = queue.Queue(maxsize)
        self.dropped = 0
        self._closed = threading.Event()
        self._sub = Subscription(session, key, self._offer)

    def _offer(self, state: State) -> None:
        try:
            self._queue.put_nowait(state)
        except queue.Full:
            self.dropped += 1

    @property
    def undecodable(self) -> int:
        return self._sub.undecodable

    def get(self, timeout: float | None = None) -> State | None:
        """The next state, or None after timeout seconds (or once closed)."""
        if self._closed.is_set() and self._queue.empty():
            return None
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
        return None if item is self._CLOSED else item

    def __iter__(self):
        return self

    def __next__(self) -> State:
        while True:
            state = self.get(timeout=0.5)
            if state is not None:
                return state
            if self._closed.is_set():
                raise StopIteration

    def close(self) -> None:
        if not self._closed.is_set():
            self._closed.set()
            self._sub.close()
            try:
                self._queue.put_nowait(self._CLOSED)
            except queue.Full:
                pass

    def __enter__(self) -> "Stream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
