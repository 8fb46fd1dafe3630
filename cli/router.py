"""``sct router``: a zenoh router that services, adapters and monitors connect to as clients.

It is a zenoh session of the Python binding opened in ``router`` mode (no ``zenohd`` binary
needed), with the bus flags every other command takes: ``--listen`` where the clients connect
(default tcp/127.0.0.1:7447), ``--connect`` to the routers of other sites, ``--config`` for a
zenoh JSON5 file (TLS, user/password, access control), ``--settings`` for an sct TOML file.
It holds no sct state: kill it and restart it, and the clients reconnect.  SIGTERM stops it
(exit 0), Ctrl-C too (exit 130).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from dataclasses import replace
from types import FrameType

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.serve import LOG_LEVELS, setup_logging
from sensorimotor.services.bus import (
    DEFAULT_ENDPOINT,
    add_bus_arguments,
    open_session,
    settings_from_args,
)

log = logging.getLogger("sct.router")


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    bus = settings_from_args(args).with_defaults(listen=(DEFAULT_ENDPOINT,))
    if bus.mode not in (None, "router"):
        raise UsageError(f"sct router runs in zenoh mode router, not {bus.mode!r}")
    bus = replace(bus, mode="router")
    stop = threading.Event()
    interrupted = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if signum == signal.SIGINT:
            interrupted.set()
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with open_session(bus) as session:
            where = ", ".join(bus.listen) or "the endpoints of its zenoh config"
            also = f"; connected to {', '.join(bus.connect)}" if bus.connect else ""
            log.info("router %s up: listening on %s%s", session.zid(), where, also)
            while not stop.wait(0.2):
                pass
        log.info("router stopped")
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)
    return 130 if interrupted.is_set() else 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "router",
        help="run a zenoh router for a fleet: services, adapters and monitors connect to it",
        description=(
            "A zenoh router (the zenoh binding's router mode). Start one per site; run the "
            "services, adapters and monitors with --mode client --connect ENDPOINT to it, "
            "and connect the routers of several sites to each other with --connect. "
            "docs/deploy.md shows whole fleets."
        ),
    )
    p.add_argument("--log-level", choices=LOG_LEVELS, default="info", help="default: info")
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config the router listens on {DEFAULT_ENDPOINT}."
    p.set_defaults(func=run)
