"""The command-line commands that talk to zenoh: serve, simulate, replay, query, watch.

`posedot.cli` adds them to its parser; everything zenoh is imported when a command runs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_service_commands(sub, positive, input_args) -> None:
    """The service's subcommands on posedot's subparsers (positive: the CLI's positive-seconds type;
    input_args(parser): the flags that say how to read a recording)."""
    _add_serve(sub, positive)
    _add_simulate(sub, positive)
    _add_replay(sub, positive, input_args)
    _add_query(sub, positive)
    _add_watch(sub, positive)
    _add_status(sub)


def _add_serve(sub, positive) -> None:
    sv = sub.add_parser("serve", help="run the zenoh service")
    sv.add_argument("--config", help="posedot settings, TOML (see config/posedot.toml)")
    sv.add_argument("--zenoh-config", help="zenoh's own JSON5 configuration, honoured as given")
    sv.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    sv.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to, e.g. tcp/router:7447 (repeatable)")
    sv.set_defaults(func=cmd_serve)


_ADVANCED_HELP = ("publish on zenoh.ext AdvancedPublishers (a cache of 10000 poses a key, heartbeats), so that a service "
                  "with [input] advanced = true gets back what a cut link lost")


def _add_simulate(sub, positive) -> None:
    sm = sub.add_parser("simulate", help="publish simulated mocap poses (and their truth) on zenoh")
    sm.add_argument("--bodies", type=int, default=3)
    sm.add_argument("--rate", type=positive, default=200.0, help="poses per second per body")
    sm.add_argument("--duration", type=positive, default=None, help="seconds (default: until interrupted)")
    sm.add_argument("--noise-mm", type=float, default=0.2, help="position noise, mm (1 σ)")
    sm.add_argument("--noise-deg", type=float, default=0.1, help="orientation noise, degrees (1 σ)")
    sm.add_argument("--dropout", type=float, default=0.0, help="probability that a pose is lost (valid: false)")
    sm.add_argument("--flip", type=float, default=0.0, help="probability that a quaternion's sign is flipped")
    sm.add_argument("--frames", action="store_true", help="publish frames of all bodies on the frame key")
    sm.add_argument("--key", default="mocap/{body}/pose")
    sm.add_argument("--frame-key", default="mocap/frame")
    sm.add_argument("--no-truth", action="store_true", help="do not publish sim/<body>/truth")
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--echo", action="store_true", help="print, once a second, the estimates received against the truth")
    sm.add_argument("--advanced", action="store_true", help=_ADVANCED_HELP)
    _client_args(sm)
    sm.set_defaults(func=cmd_simulate)


def _add_replay(sub, positive, input_args) -> None:
    rp = sub.add_parser("replay", help="publish a recording to the live service, at its own pace or faster")
    rp.add_argument("input", help="recording: posedot CSV, TUM or EuRoC")
    rp.add_argument("--body", help="body name (default: the file's name)")
    rp.add_argument("--speed", type=float, default=1.0, help="pace factor; 0 sends as fast as possible (default 1)")
    rp.add_argument("--loop", action="store_true", help="start over at the end, timestamps shifted to keep increasing")
    input_args(rp)
    rp.add_argument("--key", default="mocap/{body}/pose")
    rp.add_argument("--advanced", action="store_true", help=_ADVANCED_HELP)
    _client_args(rp)
    rp.set_defaults(func=cmd_replay)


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

    from .tools import statuses

    def work(session) -> int:
        replies = [r for r in statuses(session, args.prefix) if not args.instance or r["instance"] == args.instance]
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

    return _with_session(args, "status", work)


def cmd_serve(args) -> int:
    from .run import serve

    return serve(args.config, args.zenoh_config, args.listen, args.connect)


class _NoService(RuntimeError):
    pass


EXIT_NO_SERVICE = 1


def _with_session(args, command: str, work) -> int:
    """Run work(session) on a client session; exit 1, naming where it looked, when no service answered within --wait."""
    try:
        session = _client_session(args)
    except _NoService as exc:
        print(f"posedot {command}: {exc}", file=sys.stderr)
        return EXIT_NO_SERVICE
    except ValueError as exc:  # a malformed endpoint or configuration
        print(f"posedot {command}: {exc}", file=sys.stderr)
        return 2
    try:
        return work(session)
    finally:
        session.close()


def _client_session(args):
    """A zenoh session for the client commands: --zenoh-config, or a peer on --connect/--listen (default DEFAULT_CONNECT).

    Waits up to --wait seconds for a posedot service's liveliness token (prefix
    --prefix), and raises _NoService, naming the endpoints tried, if none comes.
    """
    import zenoh

    from .zconfig import check_endpoints, zenoh_config

    connect = args.connect or ([] if args.listen or args.zenoh_config else [DEFAULT_CONNECT])
    check_endpoints([*connect, *(args.listen or [])])
    where = args.zenoh_config or ", ".join([*connect, *(f"listening on {e}" for e in args.listen or [])])
    try:
        session = zenoh.open(zenoh_config(file=args.zenoh_config, listen=args.listen or (), connect=connect))
    except zenoh.ZError as exc:  # a client (router mode) that reaches no router, a port in use, a bad file
        raise _NoService(f"cannot open a zenoh session on {where}: {exc}") from None
    if args.wait <= 0:
        return session  # asked not to wait: a publisher into a network where the service may come later
    prefix = getattr(args, "prefix", "posedot")
    deadline = time.monotonic() + args.wait
    while not [r for r in session.liveliness().get(f"{prefix}/@alive/*", timeout=1.0) if r.ok]:
        if time.monotonic() > deadline:
            session.close()
            raise _NoService(f"no posedot service ({prefix}/@alive/*) answered on {where} within {args.wait:g} s: "
                             "is `posedot serve` running there? (--connect ENDPOINT, --wait S)")
        time.sleep(0.2)
    time.sleep(0.2)  # the service's token proves the route; let declarations settle before the first put or get
    return session


def cmd_replay(args) -> int:
    from posedot.recordings import CsvError

    from .tools import replay, service_input, statuses

    body = args.body or Path(args.input).stem
    read = {"quat_order": args.quat_order, "columns": args.columns, "position_unit": args.position_unit, "time_unit": args.time_unit}

    def work(session) -> int:
        try:  # sent in the units and quaternion order the service reads
            target = service_input(statuses(session)) if args.wait > 0 else None
            sent = replay(session, args.input, body, key=args.key, speed=args.speed, loop=args.loop, format=args.format, advanced_pub=args.advanced,
                          read=read, target=target)
        except (CsvError, ValueError) as exc:
            print(f"posedot replay: {exc}", file=sys.stderr)
            return 2
        print(f"posedot replay: sent {sent} poses of {body} on {args.key.replace('{body}', body)}", file=sys.stderr)
        return 0

    return _with_session(args, "replay", work)


def cmd_query(args) -> int:
    from .tools import query, write_messages

    def work(session) -> int:
        selector, msgs, errors = query(
            session, args.body, prefix=args.prefix, last=args.last, start=args.start, end=args.end,
            window=args.window, mode=args.mode, limit=args.limit,
        )
        for e in errors:
            print(f"posedot query: {selector}: {e}", file=sys.stderr)
        if errors and not msgs:
            return 2
        if not msgs:
            print(f"posedot query: {selector}: no estimates (is the body right, and the range inside the history?)", file=sys.stderr)
            return 1
        write_messages(msgs, args.format)
        return 0

    return _with_session(args, "query", work)


def cmd_watch(args) -> int:
    from .tools import watch

    def work(session) -> int:
        watch(session, prefix=args.prefix, interval=args.interval, count=args.count)
        return 0

    return _with_session(args, "watch", work)


def cmd_simulate(args) -> int:
    from .simulator import simulate

    def work(session) -> int:
        sent = simulate(
            session,
            bodies=args.bodies,
            rate=args.rate,
            duration=args.duration,
            noise_mm=args.noise_mm,
            noise_deg=args.noise_deg,
            dropout=args.dropout,
            flip=args.flip,
            frames=args.frames,
            key=args.key,
            frame_key=args.frame_key,
            with_truth=not args.no_truth,
            seed=args.seed,
            echo=args.echo,
            advanced_pub=args.advanced,
        )
        print(f"posedot simulate: sent {sent} poses", file=sys.stderr)
        return 0

    return _with_session(args, "simulate", work)


def _client_args(p) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", help="zenoh's own JSON5 configuration")
    p.add_argument("--wait", type=float, default=5.0, metavar="S",
                   help="wait up to S seconds for a posedot service to be alive, else exit 1 (default 5; 0: do not wait)")
