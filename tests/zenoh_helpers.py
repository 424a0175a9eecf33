"""Real zenoh sessions on 127.0.0.1 for the tests: multicast scouting off, ports chosen here."""

from __future__ import annotations

import socket
import threading
import time

import zenoh

from posedot_service import wire
from posedot_service.zconfig import SERVICE_TX_BATCHES, zenoh_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(listen=None, connect=None, mode: str = "peer", service: bool = False) -> zenoh.Config:
    """A test session; service=True: as `posedot serve` opens its own (timestamping, deeper transmit queue)."""
    as_list = lambda e: list(e) if isinstance(e, (list, tuple)) else [e] if e else []  # noqa: E731
    return zenoh_config(mode=mode, listen=as_list(listen), connect=as_list(connect),
                        timestamping=service, tx_batches=SERVICE_TX_BATCHES if service else None)


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_for(cond, timeout: float = 10.0, what: str = "condition"):
    """cond()'s first true value, polled every 20 ms for up to timeout seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if value := cond():
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


class Collector:
    """Subscribes to a key expression and keeps the decoded messages."""

    def __init__(self, session: zenoh.Session, key: str):
        self.items: list = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        msg = wire.loads(sample.payload.to_bytes(), str(sample.encoding))
        with self._lock:
            self.items.append((str(sample.key_expr), msg, sample.timestamp, str(sample.encoding)))

    def messages(self, body=None, mode=None):
        with self._lock:
            return [m for _, m, _, _ in self.items if (body is None or m["body"] == body) and (mode is None or m["mode"] == mode)]


def get(session: zenoh.Session, selector: str, timeout: float = 10.0):
    """All replies to a query (consolidation NONE): ([(key, decoded)], [error strings])."""
    ok, err = [], []
    for r in session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        if r.ok is not None:
            enc = str(r.ok.encoding)
            ok.append((str(r.ok.key_expr), wire.loads(r.ok.payload.to_bytes(), enc)))
        else:
            err.append(r.err.payload.to_string())
    return ok, err


def settle(session: zenoh.Session, prefix: str = "posedot", timeout: float = 10.0) -> None:
    """Returns once the service is reachable and has seen what this session declared before.

    The service's liveliness token proves the link; a @status round trip then follows the
    session's earlier declarations (subscribers) over that link, so the service knows them.
    """
    wait_for(lambda: any(r.ok is not None for r in session.liveliness().get(f"{prefix}/@alive/*", timeout=timeout)),
             timeout=timeout, what="the service's liveliness token")
    wait_for(lambda: get(session, f"{prefix}/@status", timeout=timeout)[0], timeout=timeout, what="a @status reply")
