"""The one way posedot builds a zenoh configuration: for the client, serve, the CLI, the benchmarks and the tests."""

from __future__ import annotations

import json

import zenoh

PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")


def check_endpoints(endpoints) -> None:
    """ValueError naming the first endpoint that is not `<protocol>/<address>` (zenoh's own error says less)."""
    for e in endpoints:
        proto, sep, addr = str(e).partition("/")
        if not sep or not addr or proto not in PROTOCOLS:
            hint = f"; write tcp/{e}" if not sep else ""
            raise ValueError(f"endpoint {e!r} is not <protocol>/<address> with a protocol of {', '.join(PROTOCOLS[:5])}, ...{hint}")


def zenoh_config(*, file=None, mode: str = "peer", listen=(), connect=(), multicast: bool = False,
                 timestamping: bool = False, tx_batches: int | None = None) -> zenoh.Config:
    """zenoh's own JSON5 file as given, or a session of this mode; listen/connect, when given, replace the endpoints.

    Multicast scouting is off unless asked for: endpoints are explicit.
    """
    if file:
        conf = zenoh.Config.from_file(str(file))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
        if timestamping:  # zenoh stamps each sample on receipt and each put, not Python
            conf.insert_json5("timestamping/enabled", "true")
        if tx_batches:
            conf.insert_json5("transport/link/tx/queue/size/data", str(int(tx_batches)))
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if file and listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if file and connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf
