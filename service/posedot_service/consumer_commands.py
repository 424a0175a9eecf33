"""The command-line commands of a service's consumers, on posedot.client: query, watch, status, view."""

from __future__ import annotations

import sys

from .client_session import EXIT_NO_SERVICE
from .client_session import client_args as _client_args
from .client_session import with_session as _with_session


def add_consumer_commands(sub, positive) -> None:
    _add_query(sub, positive)
    _add_watch(sub, positive)
    _add_status(sub)
    _add_view(sub, positive)


def _add_query(sub, positive) -> None:
    qy = sub.add_parser("query", help="ask a running service for a body's history, or re-estimate it")
    qy.add_argument("body")
    span = qy.add_mutually_exclusive_group()
    span.add_argument("--last", metavar="DURATION", help="e.g. 10s, 500ms, 2m (Unix-epoch streams)")
    span.add_argument("--from", dest="start", metavar="TIME", help="seconds in the stream's time base, RFC3339 or now(-10s)")
    qy.add_argument("--to", dest="end", metavar="TIME")
    qy.add_argument("--window", type=positive, help="re-estimate the range with this window (s)")
    qy.add_argument("--mode", choices=("centered", "causal"))
    qy.add_argument("--limit", type=int)
    qy.add_argument("--format", choices=("csv", "json"), default="csv")
    qy.add_argument("--prefix", default="posedot")
    _client_args(qy)
    qy.set_defaults(func=cmd_query)


def _add_watch(sub, positive) -> None:
    wt = sub.add_parser("watch", help="a live table of the bodies a running service estimates")
    wt.add_argument("--interval", type=positive, default=0.25, help="seconds between refreshes (default 0.25)")
    wt.add_argument("--count", type=int, help="refresh this many times, then stop (default: until Ctrl-C)")
    wt.add_argument("--prefix", default="posedot")
    _client_args(wt)
    wt.set_defaults(func=cmd_watch)


def _add_status(sub) -> None:
    st = sub.add_parser("status", help="ask every running instance for its health: exit 0 if all are ok, 3 if one is not")
    st.add_argument("--instance", help="only this instance (its [instance] name); empty: every one")
    st.add_argument("--prefix", default="posedot")
    st.add_argument("--json", action="store_true", help="print the @status replies as JSON lines")
    _client_args(st)
    st.set_defaults(func=cmd_status)


def cmd_status(args) -> int:
    """For a supervisor's healthcheck, and for people: each instance's health in a line."""
    import json

    def work(client) -> int:
        replies = [r for r in client.status() if not args.instance or r["instance"] == args.instance]
        if not replies:
            print(f"posedot status: no @status reply{f' from instance {args.instance!r}' if args.instance else ''}", file=sys.stderr)
            return EXIT_NO_SERVICE
        for r in sorted(replies, key=lambda r: r["instance"]):
            if args.json:
                print(json.dumps(r))
            else:
                q = r["queue"]
                print(f"{r['instance']}: {r['health']}, up {r['uptime_s']:.0f} s, {len(r['bodies'])} bodies, "
                      f"queue {q['depth']} (dropped {q['dropped']})")
        return 0 if all(r["health"] == "ok" for r in replies) else 3

    return _with_session(args, "status", work, client=True, timeout=2.0)  # a healthcheck: @status answers within 50 ms


def cmd_query(args) -> int:
    from posedot.client import QueryRefused, UnknownBody

    from .tools import write_messages

    def work(client) -> int:
        start, end = (f"now(-{args.last})", None) if args.last is not None else (args.start, args.end)
        what = f"{args.prefix}/{args.body}"
        try:
            if args.window is not None:
                states = client.estimated_states(args.body, start, end, window=args.window, mode=args.mode)
            elif start is None and end is None:  # no range: the latest state, as the protocol's bare selector gives
                latest = client.latest(args.body, mode=args.mode)
                states = [] if latest is None else [latest]
            else:
                states = client.states(args.body, start, end, limit=args.limit, mode=args.mode)
        except UnknownBody as exc:
            print(f"posedot query: {what}: no estimates: {exc}", file=sys.stderr)
            return 1
        except QueryRefused as exc:
            for text in exc.texts:
                print(f"posedot query: {exc.selector}: {text}", file=sys.stderr)
            if not exc.states:
                return 2
            states = exc.states
        except ValueError as exc:  # a body name or time bound the client refused
            print(f"posedot query: {exc}", file=sys.stderr)
            return 2
        if not states:
            print(f"posedot query: {what}: no estimates (is the range inside the history?)", file=sys.stderr)
            return 1
        write_messages([s.message for s in states], args.format)
        return 0

    return _with_session(args, "query", work, client=True, timeout=30.0)  # a re-estimate of a long range takes a while


def cmd_watch(args) -> int:
    from .tools import watch

    def work(client) -> int:
        watch(client, interval=args.interval, count=args.count)
        return 0

    return _with_session(args, "watch", work, client=True, timeout=2.0)  # each refresh asks every @status


def _add_view(sub, positive) -> None:
    vw = sub.add_parser("view", help="stream the live estimates into Foxglove (WebSocket server, MCAP file) or Rerun")
    vw.add_argument("--body", default="*", help="a body, or a one-chunk wildcard (default *: every body)")
    vw.add_argument("--mode", choices=("centered", "causal"), help="only this estimator's states (default: every mode)")
    vw.add_argument("--host", default="127.0.0.1", help="the Foxglove server's address (0.0.0.0: every interface)")
    vw.add_argument("--port", type=int, default=8765, help="the Foxglove server's port (default 8765; 0: any free one)")
    vw.add_argument("--no-server", action="store_true", help="no Foxglove server: only the files asked for")
    vw.add_argument("--mcap", metavar="FILE", help="also record the same channels to this MCAP file (Foxglove opens it offline)")
    vw.add_argument("--overwrite", action="store_true", help="replace an existing --mcap file")
    vw.add_argument("--rerun", action="store_true", help="also spawn a Rerun viewer (pip install rerun-sdk)")
    vw.add_argument("--rrd", metavar="FILE", help="also save to a Rerun .rrd file, where no viewer runs")
    vw.add_argument("--duration", type=positive, help="seconds, then stop (default: until Ctrl-C)")
    vw.add_argument("--prefix", default="posedot")
    _client_args(vw)
    vw.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    from posedot.view import FoxgloveSink, view

    sinks = []
    try:
        if not args.no_server or args.mcap:
            sinks.append(FoxgloveSink(host=args.host, port=None if args.no_server else args.port, mcap=args.mcap, overwrite=args.overwrite))
        if args.rerun or args.rrd:
            from posedot.view.rerun_sink import RerunSink

            sinks.append(RerunSink(spawn=args.rerun, rrd=args.rrd))
    except (RuntimeError, ValueError, OSError) as exc:  # an extra not installed, a port in use, a file that exists
        print(f"posedot view: {exc}", file=sys.stderr)
        for s in sinks:
            s.close()
        return 2
    if not sinks:
        print("posedot view: nothing to show: --no-server needs --mcap, --rerun or --rrd", file=sys.stderr)
        return 2
    for s in sinks:
        print(f"posedot view: {s.describe()}", file=sys.stderr)

    def work(client) -> int:
        counts = view(client, sinks, body=args.body, duration=args.duration, mode=args.mode)
        print(f"posedot view: {counts['states']} states shown, {counts['dropped']} dropped, {counts['sink_errors']} failed",
              file=sys.stderr)
        return 0

    try:
        return _with_session(args, "view", work, client=True)
    finally:
        for s in sinks:
            s.close()
