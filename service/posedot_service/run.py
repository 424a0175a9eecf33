"""`posedot serve`: open the zenoh session, run the service until SIGINT/SIGTERM."""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading

import zenoh

from .config import Settings, SettingsError, load_settings
from .service import Service
from .zconfig import SERVICE_TX_BATCHES, check_endpoints
from .zconfig import zenoh_config as build

EXIT_UNHEALTHY = 3  # a thread died or stalled: restart me


def zenoh_config(settings: Settings, zenoh_config_file=None, listen=None, connect=None) -> zenoh.Config:
    """zenoh's own JSON5 file as given, or one built from [zenoh]; --listen/--connect replace its endpoints."""
    z = settings.zenoh
    if zenoh_config_file:
        return build(file=zenoh_config_file, listen=listen or (), connect=connect or ())
    return build(mode=z.mode, listen=listen or z.listen, connect=connect or z.connect, multicast=z.multicast_scouting,
                 timestamping=True, tx_batches=SERVICE_TX_BATCHES)


def _timestamping(conf: zenoh.Config) -> bool:
    """Whether the session stamps every sample itself (then the service need not)."""
    try:
        value = json.loads(conf.get_json("timestamping/enabled"))
    except Exception:  # noqa: BLE001 - absent or unreadable: stamp in the service
        return False
    return value is True or (isinstance(value, dict) and value.get(json.loads(conf.get_json("mode"))) is True)


def serve(config_file=None, zenoh_config_file=None, listen=None, connect=None) -> int:
    try:
        settings = load_settings(config_file)
    except SettingsError as exc:
        print(f"posedot serve: {exc}", file=sys.stderr)
        return 2
    sys.setswitchinterval(0.0005)  # folds and queries get the GIL from the busy worker quickly
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        check_endpoints([*(listen or settings.zenoh.listen), *(connect or settings.zenoh.connect)])
    except ValueError as exc:
        print(f"posedot serve: {exc}", file=sys.stderr)
        return 2
    try:
        conf = zenoh_config(settings, zenoh_config_file, listen, connect)
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh reports config and endpoint errors this way
        print(f"posedot serve: cannot open the zenoh session: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    service = Service(settings, session, stamped_by_zenoh=_timestamping(conf))
    failure: list = []
    service.on_failure = lambda reason: (failure.append(reason), stop.set())
    service.start()
    print(f"posedot serve: {settings.instance} running; SIGINT or SIGTERM stops", file=sys.stderr, flush=True)
    while not stop.wait(0.5):
        pass
    if failure:  # a supervisor restarts it; draining a broken service could hang, so only the session is closed
        print(f"posedot serve: unhealthy, exiting: {failure[0]}", file=sys.stderr, flush=True)
        session.close()
        return EXIT_UNHEALTHY
    service.stop()
    session.close()
    print("posedot serve: stopped", file=sys.stderr, flush=True)
    if not service.warm.is_set():  # the warm-up thread may be inside LLVM, where the interpreter's teardown is unsafe
        logging.shutdown()
        os._exit(0)
    return 0
