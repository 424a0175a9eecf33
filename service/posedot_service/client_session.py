"""The client commands' zenoh session: --connect/--listen/--zenoh-config, and a wait for a live service."""

from __future__ import annotations

import sys
import time

EXIT_NO_SERVICE = 1  # no service answered


def wait_until_warm(c, seconds: float, command: str) -> None:
    """Until an instance says health "ok": poses sent while it compiles its kernels (minutes, the first start after
    an install or an update) wait in its queue, and a short run would end before any is estimated."""
    from posedot.client import ServiceUnavailable

    deadline, said = time.monotonic() + seconds, False
    while True:
        health = [r.get("health") for r in c.status() if isinstance(r, dict)]
        if "ok" in health:
            return
        if not said and "warming" in health:
            print(f"posedot {command}: the service is warming up (compiling its kernels, once per install or update); waiting",
                  file=sys.stderr, flush=True)
            said = True
        if time.monotonic() > deadline:
            raise ServiceUnavailable(f"no posedot service became ready (health \"ok\") within {seconds:g} s; health: {health}")
        time.sleep(0.5)


def with_session(args, command: str, work, client: bool = False, timeout: float = 10.0, warm: bool = False) -> int:
    """Run work(session), or work(Client) with client, on --connect/--listen/--zenoh-config (default DEFAULT_CONNECT).

    Waits up to --wait seconds for a posedot service's liveliness token (prefix --prefix), and with warm for its
    health "ok" too;
    exit 1, naming where it looked, when none comes; 2 for a malformed endpoint or file.
    """
    from posedot.client import Client, ServiceUnavailable

    try:
        c = Client(connect=args.connect, listen=args.listen, config=args.zenoh_config, prefix=getattr(args, "prefix", "posedot"),
                   timeout=timeout)
    except ServiceUnavailable as exc:  # a client (router mode) that reaches no router, a port in use, a bad file
        print(f"posedot {command}: {exc}", file=sys.stderr)
        return EXIT_NO_SERVICE
    except ValueError as exc:
        print(f"posedot {command}: {exc}", file=sys.stderr)
        return 2
    try:
        if args.wait > 0:  # not waiting: a publisher into a network where the service may come later
            started = time.monotonic()
            c.wait_for_service(args.wait)
            if warm:
                wait_until_warm(c, args.wait - (time.monotonic() - started), command)
        return work(c if client else c.session)
    except ServiceUnavailable as exc:
        print(f"posedot {command}: {exc} (--connect ENDPOINT, --wait S)", file=sys.stderr)
        return EXIT_NO_SERVICE
    finally:
        c.close()


def client_args(p) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", help="zenoh's own JSON5 configuration")
    p.add_argument("--wait", type=float, default=5.0, metavar="S",
                   help="wait up to S seconds for a posedot service to be alive (simulate, replay: and warmed up), "
                        "else exit 1 (default 5; 0: do not wait)")
