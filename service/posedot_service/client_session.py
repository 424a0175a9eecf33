"""The client commands' zenoh session: --connect/--listen/--zenoh-config, and a wait for a live service."""

from __future__ import annotations

import sys

EXIT_NO_SERVICE = 1  # no service answered


def with_session(args, command: str, work, client: bool = False, timeout: float = 10.0) -> int:
    """Run work(session), or work(Client) with client, on --connect/--listen/--zenoh-config (default DEFAULT_CONNECT).

    Waits up to --wait seconds for a posedot service's liveliness token (prefix --prefix);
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
            c.wait_for_service(args.wait)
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
                   help="wait up to S seconds for a posedot service to be alive, else exit 1 (default 5; 0: do not wait)")
