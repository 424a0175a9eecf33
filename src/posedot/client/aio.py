"""`AsyncClient`: the Client's calls as coroutines, and live states as an async iterator.

zenoh-python's API is blocking; each query runs in a worker thread (asyncio.to_thread),
and live states cross from zenoh's thread to the event loop with call_soon_threadsafe.
"""

from __future__ import annotations

import asyncio
import functools

from .client import Client
from .records import History, Poses, State


class AsyncClient:
    """The same arguments as Client; `async with AsyncClient(...) as c: s = await c.latest("drone1")`."""

    def __init__(self, *args, **kwargs):
        self.sync = Client(*args, **kwargs)

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        await asyncio.to_thread(self.sync.close)

    async def _call(self, method, *args, **kwargs):
        return await asyncio.to_thread(functools.partial(method, *args, **kwargs))

    async def wait_for_service(self, timeout: float | None = None) -> list[str]:
        return await self._call(self.sync.wait_for_service, timeout)

    async def status(self, since=None) -> list[dict]:
        return await self._call(self.sync.status, since)

    async def latest(self, body: str, mode: str | None = None) -> State | None:
        return await self._call(self.sync.latest, body, mode)

    async def states(self, body: str, start=None, end=None, limit=None, mode=None) -> list[State]:
        return await self._call(self.sync.states, body, start, end, limit, mode)

    async def history(self, body: str, start=None, end=None, limit=None, mode=None) -> History:
        return await self._call(self.sync.history, body, start, end, limit, mode)

    async def estimate(self, body: str, start=None, end=None, window=None, mode=None, method=None) -> History:
        return await self._call(self.sync.estimate, body, start, end, window, mode, method)

    async def poses(self, body: str, start=None, end=None, limit=None) -> Poses:
        return await self._call(self.sync.poses, body, start, end, limit)

    def stream(self, body: str, maxsize: int = 100_000) -> "AsyncStream":
        """`async for state in client.stream("drone1"):` ... (close() or leave `async with` to stop)."""
        return AsyncStream(self.sync, body, maxsize)


class AsyncStream:
    """Live states in an asyncio queue; past maxsize unread, new ones are dropped and counted in `dropped`."""

    def __init__(self, client: Client, body: str, maxsize: int):
        self._loop = asyncio.get_running_loop()
        self._queue: asyncio.Queue = asyncio.Queue(maxsize)
        self.dropped = 0
        self._sub = client.subscribe(body, self._from_zenoh)
        self._closed = False

    def _from_zenoh(self, state: State) -> None:
        try:
            self._loop.call_soon_threadsafe(self._offer, state)
        except RuntimeError:  # the loop has closed: nobody is listening any more
            pass

    def _offer(self, state: State) -> None:
        try:
            self._queue.put_nowait(state)
        except asyncio.QueueFull:
            self.dropped += 1

    _CLOSED = object()

    def __aiter__(self) -> "AsyncStream":
        return self

    async def __anext__(self) -> State:
        state = await self.get()
        if state is None:
            raise StopAsyncIteration
        return state

    async def get(self, timeout: float | None = None) -> State | None:
        """The next state; None after timeout seconds, or once closed."""
        if self._closed and self._queue.empty():
            return None
        try:
            item = await asyncio.wait_for(self._queue.get(), timeout)
        except asyncio.TimeoutError:
            return None
        return None if item is self._CLOSED else item

    def close(self) -> None:
        """Stops the subscription; a reader waiting for the next state gets the end of the stream."""
        if not self._closed:
            self._closed = True
            self._sub.close()
            self._loop.call_soon_threadsafe(self._wake_readers)

    def _wake_readers(self) -> None:
        try:
            self._queue.put_nowait(self._CLOSED)
        except asyncio.QueueFull:
            pass

    async def __aenter__(self) -> "AsyncStream":
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()
