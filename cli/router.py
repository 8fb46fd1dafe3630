"""``sct router``: a zenoh router that services, adapters and monitors connect to as clients.

Two engines, the same flags: ``--engine binding`` (the default) opens a zenoh session of the
Python binding in ``router`` mode in this process (no ``zenohd`` binary needed);
``--engine zenohd`` runs the native ``zenohd`` router (``--zenohd PATH``, or the one on
``PATH``) with a zenoh config file written from the same settings; ``--engine auto`` takes
``zenohd`` where it is installed and the binding otherwise.  The flags are the bus flags every
other command takes: ``--listen`` where the clients connect (default tcp/127.0.0.1:7447),
``--connect`` to the routers of other sites, ``--config`` for a zenoh JSON5 file (TLS,
user/password, access control), ``--settings`` for an sct TOML file.  It holds no sct state:
kill it and restart it, and the clients reconnect.  SIGTERM stops it (exit 0), Ctrl-C too
(exit 130).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from dataclasses import replace
from pathlib import Path
from types import FrameType

from sensorimotor.cli.busargs import add_bus_arguments, settings_from_args
from sensorimotor.cli.command import add_command
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.serve import LOG_LEVELS, setup_logging
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, open_session

log = logging.getLogger("sct.router")

SUMMARY = "run a zenoh router for a fleet: services, adapters and monitors connect to it"
DESCRIPTION = (
    "A zenoh router: the zenoh binding's router mode, or the zenohd binary (--engine). Start "
    "one per site; run the services, adapters and monitors with --mode client --connect "
    "ENDPOINT to it, and connect the routers of several sites to each other with --connect. "
    "docs/deploy.md shows whole fleets."
)
ENGINES = ("binding", "zenohd", "auto")
RUST_LOG = {"debug": "debug", "info": "info", "warning": "warn", "error": "error"}


def find_zenohd(explicit: str | None) -> str | None:
    """The zenohd executable: ``explicit`` (a path or a name on PATH), else the one on PATH."""
    if explicit is not None:
        path = Path(explicit)
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
        found = shutil.which(explicit)
        if found is None:
            raise UsageError(
                f"--zenohd {explicit!r} is not an executable file nor a command on PATH; "
                "give the path of the zenohd binary, or use --engine binding"
            )
        return found
    return shutil.which("zenohd")


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    bus = settings_from_args(args).with_defaults(listen=(DEFAULT_ENDPOINT,))
    if bus.mode not in (None, "router"):
        raise UsageError(f"sct router runs in zenoh mode router, not {bus.mode!r}")
    bus = replace(bus, mode="router")
    zenohd = None
    if args.engine != "binding":
        zenohd = find_zenohd(args.zenohd)
        if zenohd is None and args.engine == "zenohd":
            raise UsageError(
                "--engine zenohd: no zenohd on PATH; install zenohd (the zenoh router "
                "binary), give its path with --zenohd PATH, or use --engine binding"
            )
    elif args.zenohd is not None:
        raise UsageError("--zenohd needs --engine zenohd or --engine auto")
    stop = threading.Event()
    interrupted = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if signum == signal.SIGINT:
            interrupted.set()
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if zenohd is not None:
            code = _run_zenohd(zenohd, bus, args.log_level, stop)
            if code != 0 and not stop.is_set():
                return code
        else:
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


def _run_zenohd(zenohd: str, bus: BusSettings, level: str, stop: threading.Event) -> int:
    """Run ``zenohd`` with ``bus`` as its config file until it exits or ``stop`` is set
    (then SIGTERM, SIGKILL after 5 s); its exit code (0 where it was stopped)."""
    conf = bus.config()  # checks the settings and the user's zenoh file before zenohd runs
    with tempfile.TemporaryDirectory(prefix="sct-router-") as folder:
        path = Path(folder) / "zenohd.json5"
        # The config may hold a password (transport/auth): readable by this user only.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(str(conf))
        env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", RUST_LOG[level])}
        where = ", ".join(bus.listen) or "the endpoints of its zenoh config"
        try:
            proc = subprocess.Popen([zenohd, "--config", str(path)], env=env)
        except OSError as exc:
            raise UsageError(f"could not start {zenohd}: {exc.strerror or exc}") from None
        log.info("router: %s (pid %d) listening on %s", zenohd, proc.pid, where)
        with proc:
            while proc.poll() is None and not stop.wait(0.2):
                pass
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                return 0
        code = proc.returncode
        if code != 0:
            log.error("%s exited with status %d (its own log above says why)", zenohd, code)
            return 1
        return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(sub, "router", summary=SUMMARY, description=DESCRIPTION, run=run)
    p.add_argument("--log-level", choices=LOG_LEVELS, default="info", help="default: info")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="binding",
        help=(
            "binding: the Python binding's router mode, in this process (default); zenohd: "
            "the native zenohd router, with a config file written from these flags; auto: "
            "zenohd where it is installed, else binding"
        ),
    )
    p.add_argument(
        "--zenohd",
        metavar="PATH",
        help="the zenohd binary for --engine zenohd/auto (default: zenohd on PATH)",
    )
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config the router listens on {DEFAULT_ENDPOINT}."
