"""The command-line commands that talk to zenoh: serve, simulate, replay, query, watch.

`posedot.cli` adds them to its parser; everything zenoh is imported when a command runs.
"""

from __future__ import annotations

import sys
from pathlib import Path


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

    return _with_session(args, "status", work, client=True)


def cmd_serve(args) -> int:
    from .run import serve

    return serve(args.config, args.zenoh_config, args.listen, args.connect)


EXIT_NO_SERVICE = 1


def _with_session(args, command: str, work, client: bool = False) -> int:
    """Run work(session), or work(Client) with client, on --connect/--listen/--zenoh-config (default DEFAULT_CONNECT).

    Waits up to --wait seconds for a posedot service's liveliness token (prefix --prefix);
    exit 1, naming where it looked, when none comes; 2 for a malformed endpoint or file.
    """
    from posedot.client import Client, ServiceUnavailable

    try:
        c = Client(connect=args.connect, listen=args.listen, config=args.zenoh_config, prefix=getattr(args, "prefix", "posedot"))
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


def cmd_replay(args) -> int:
    from posedot.recordings import CsvError

    from .tools import replay, service_input

    body = args.body or Path(args.input).stem
    read = {"quat_order": args.quat_order, "columns": args.columns, "position_unit": args.position_unit, "time_unit": args.time_unit}

    def work(client) -> int:
        try:  # sent in the units and quaternion order the service reads
            target = service_input(client.status()) if args.wait > 0 else None
            sent = replay(client.session, args.input, body, key=args.key, speed=args.speed, loop=args.loop, format=args.format, advanced_pub=args.advanced,
                          read=read, target=target)
        except (CsvError, ValueError) as exc:
            print(f"posedot replay: {exc}", file=sys.stderr)
            return 2
        print(f"posedot replay: sent {sent} poses of {body} on {args.key.replace('{body}', body)}", file=sys.stderr)
        return 0

    return _with_session(args, "replay", work, client=True)


def cmd_query(args) -> int:
    from posedot.client import QueryRefused, UnknownBody

    from .tools import write_messages

    def work(client) -> int:
        start, end = (f"now(-{args.last})", None) if args.last is not None else (args.start, args.end)
        what = f"{args.prefix}/{args.body}"
        try:
            if args.window is not None:
                states = client.estimated_states(args.body, start, end, window=args.window, mode=args.mode)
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

    return _with_session(args, "query", work, client=True)


def cmd_watch(args) -> int:
    from .tools import watch

    def work(client) -> int:
        watch(client, interval=args.interval, count=args.count)
        return 0

    return _with_session(args, "watch", work, client=True)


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
