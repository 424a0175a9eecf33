"""The command-line commands that feed or run the service: serve, simulate, replay (consumer_commands: query, watch, status, view).

`posedot.cli` adds them to its parser; everything zenoh is imported when a command runs.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .client_session import client_args as _client_args
from .client_session import with_session as _with_session
from .consumer_commands import add_consumer_commands


def add_service_commands(sub, positive, input_args) -> None:
    """The service's subcommands on posedot's subparsers (positive: the CLI's positive-seconds type;
    input_args(parser): the flags that say how to read a recording)."""
    _add_serve(sub, positive)
    _add_simulate(sub, positive)
    _add_replay(sub, positive, input_args)
    add_consumer_commands(sub, positive)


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


def cmd_serve(args) -> int:
    from .run import serve

    return serve(args.config, args.zenoh_config, args.listen, args.connect)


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

    return _with_session(args, "replay", work, client=True, warm=True)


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

    return _with_session(args, "simulate", work, warm=True)
