"""``sct serve``: run the SMC service daemon (see services/daemon.py).

Its flags are parsed here, every number checked (:mod:`sensorimotor.cli.numbers`); the service
itself (zenoh, the store, the model) is imported only when it runs, so ``sct serve --help`` is
quick.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import re
import signal
import sys
import threading
from dataclasses import replace
from types import FrameType
from typing import TYPE_CHECKING, Any

from sensorimotor.cli.busargs import add_bus_arguments
from sensorimotor.cli.dbarg import refuse_damaged
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.numbers import integer_in, number_in
from sensorimotor.services.bus import DEFAULT_ENDPOINT
from sensorimotor.services.limits import DEFAULT_LIMITS

if TYPE_CHECKING:
    from sensorimotor.services.bus import BusSettings
    from sensorimotor.services.daemon import ServeSettings
    from sensorimotor.services.service import SMCService

LOG_LEVELS = ("debug", "info", "warning", "error")
SPIN_S = 0.002
"""The service's default ``spin_s`` (services/service.py; a test keeps the two equal)."""
OWNER_TIMEOUT_S = 10.0
"""The default ``--owner-timeout`` (services/ownership.py; a test keeps the two equal)."""
A_YEAR_MIN = 366 * 24 * 60.0

milliseconds = number_in("milliseconds", 0.0, 1000.0, symbol="ms")
"""The ``--spin-ms`` type: 0 to 1000 milliseconds."""
owner_seconds = number_in("seconds", 1.0, 3600.0, symbol="s")
"""The ``--owner-timeout`` type: 1 to 3600 seconds."""
idle_minutes = number_in("minutes", 0.0, A_YEAR_MIN, symbol="min")
"""The ``--abandon-after`` and ``--park-after`` type: 0 (never) up to a year."""


_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
MIN_MEMORY = 64 << 20


def memory_size(text: str) -> int:
    """An argparse type: a memory size (``512M``, ``2G``, ``1.5GiB``, bytes), at least
    :data:`MIN_MEMORY` (a service holds about 50 MiB before its first run)."""
    match = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", text)
    if match is None:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a memory size; allowed: a number of bytes, or with K, M, G or T "
            "(as 512M, 2G)"
        )
    value = int(float(match.group(1)) * _UNITS[match.group(2).lower()])
    if value < MIN_MEMORY:
        raise argparse.ArgumentTypeError(f"{text} is too small; allowed: at least 64M")
    return value


memory_size.__name__ = "memory size"


def setup_logging(level: str) -> None:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper()),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


SERVE_CHECK_BUDGET_S = 0.5
"""How long ``sct serve``'s start may spend on SQLite's check of the log's pages (the check
reads the whole file: left to run, it would make the start grow with the log's size)."""


def run(args: argparse.Namespace) -> int:
    from sct_model.belief import BeliefConfig
    from sensorimotor.cli.busargs import settings_from_args
    from sensorimotor.services.daemon import ServeSettings, main

    setup_logging(args.log_level)
    bus = settings_from_args(args).with_defaults(listen=(DEFAULT_ENDPOINT,))
    refuse_damaged(args.db, budget_s=SERVE_CHECK_BUDGET_S)
    settings = ServeSettings(
        db=args.db,
        bus=bus,
        snapshot_every=args.snapshot_every,
        synchronous=args.synchronous,
        service_id=args.id,
        spin_s=args.spin_ms / 1000.0,
        strict=args.strict,
        owner_timeout_s=args.owner_timeout,
        belief=BeliefConfig(args.belief, hazard=args.hazard),
        limits=replace(
            DEFAULT_LIMITS,
            max_live_agents=args.max_agents,
            abandon_after_s=args.abandon_after * 60.0,
            idle_after_s=args.park_after * 60.0,
            max_memory=args.max_memory or 0,
            runs_per_key_s=args.runs_per_key,
        ),
        retain_days=args.retain_days,
        retain_events=args.retain_events,
        retain_every_s=args.retain_every * 60.0,
        archive_dir=args.archive_dir,
    )
    interrupted = threading.Event()
    held = contextlib.ExitStack()
    metrics = _metrics_or_usage_error(args.metrics)

    def ready(service: SMCService) -> None:
        _operate(service, settings, metrics, args.metrics, held)
        # the daemon stops gracefully on SIGINT and SIGTERM; Ctrl-C (SIGINT) is also told
        # apart so that the command exits 130 as after any Ctrl-C, SIGTERM with 0
        stopping = signal.getsignal(signal.SIGINT)
        if threading.current_thread() is threading.main_thread() and callable(stopping):

            def on_interrupt(signum: int, frame: FrameType | None) -> None:
                interrupted.set()
                stopping(signum, frame)

            signal.signal(signal.SIGINT, on_interrupt)
        log_start(settings, service)

    with held:
        code = main(settings, ready=ready)
    return 130 if code == 0 and interrupted.is_set() else code


def _metrics_or_usage_error(port: int | None) -> type[Any] | None:
    """The metrics class where ``--metrics`` is given (prometheus-client installed)."""
    if port is None:
        return None
    if not 0 <= port <= 65535:
        raise UsageError(f"--metrics {port}; allowed: a TCP port 0..65535")
    try:
        from sensorimotor.services.metrics import Metrics, _prometheus

        _prometheus()
    except ImportError as exc:
        raise UsageError(f"--metrics: {exc}") from None
    return Metrics


def _operate(
    service: SMCService,
    settings: ServeSettings,
    metrics_class: type[Any] | None,
    port: int | None,
    held: contextlib.ExitStack,
) -> None:
    """What an operator sees once the service is up: the metrics endpoint, systemd's
    readiness and watchdog (services/notify.py), STOPPING=1 on SIGTERM."""
    from sensorimotor.services.notify import Watchdog, notify

    if metrics_class is not None and port is not None:
        from sensorimotor.store.engine import resolve_url, sqlite_path

        path = sqlite_path(resolve_url(settings.db))
        metrics = metrics_class(
            log_bytes=(lambda: _file_bytes(path)) if path is not None else None,
            agents=lambda: len(service.fold.agents),
            steps=lambda: service.stats.actions,
            rejections=lambda: {r: v["count"] for r, v in service.rejections.as_dict().items()},
        )
        service.committer.on_commit = metrics.observe_commit
        try:
            bound = held.enter_context(metrics.serve(port))
        except OSError as exc:
            raise UsageError(f"--metrics {port}: {exc.strerror or exc}; give a free port") from None
        logging.getLogger("sct.service").info("metrics on http://127.0.0.1:%d/metrics", bound)
    stopping = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread() and callable(stopping):

        def on_term(signum: int, frame: FrameType | None) -> None:
            notify("STOPPING=1")
            stopping(signum, frame)

        signal.signal(signal.SIGTERM, on_term)
    held.enter_context(Watchdog(lambda: service.failed is None))
    notify(f"READY=1\nSTATUS=service {service.id} up")


def _file_bytes(path: str | os.PathLike[str]) -> float:
    """Bytes of a SQLite log with its write-ahead log."""
    total = 0
    for name in (str(path), f"{path}-wal", f"{path}-shm"):
        with contextlib.suppress(OSError):
            total += os.path.getsize(name)
    return float(total)


def bus_summary(bus: BusSettings) -> str:
    """The zenoh mode and endpoints the session was opened with, as its config has them (a
    zenoh config file's, with what the flags set over it): "router listening on
    tcp/127.0.0.1:7447 (zenoh config z.json5)"."""
    import json

    conf = bus.config()

    def value(key: str) -> Any:
        return json.loads(conf.get_json(key))

    mode = str(value("mode") or "peer")

    def endpoints(key: str) -> list[str]:
        found = value(key) or []
        if isinstance(found, dict):  # zenoh's per-mode form: {router: [...], peer: [...]}
            found = found.get(mode) or []
        return [str(e) for e in found]

    listen, connect = endpoints("listen/endpoints"), endpoints("connect/endpoints")
    where = f"{mode} listening on {', '.join(listen) or 'no endpoint'}"
    if connect:
        where += f", connecting to {', '.join(connect)}"
    if bus.zenoh_config is not None:
        where += f" (zenoh config {bus.zenoh_config})"
    return where


def log_start(settings: ServeSettings, service: SMCService) -> None:
    """Say where the service listens and which log it writes, once it is up."""
    logging.getLogger("sct.service").info(
        "service %s up: zenoh %s; log %s",
        service.id,
        bus_summary(settings.bus),
        getattr(service.recorder, "where", settings.db),
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "serve",
        help="run the SMC service: log, fold, decide and publish actions",
        description=(
            "The SMC service daemon. For each observation on sct/<agent>/obs it folds the "
            "observation into the agent's model, selects the next action with the agent's "
            "strategy, appends both to the log and publishes the action on "
            "sct/<agent>/action. Rewards (sct/<agent>/reward), objects and control messages "
            "are logged and folded too; sct/<agent>/state answers the model state. On start "
            "it resumes every run from the latest snapshot and the log's tail, and logs where it "
            "listens and which log it writes. SIGTERM stops it gracefully (exit 0), and so "
            "does Ctrl-C (SIGINT; exit 130)."
        ),
    )
    p.add_argument(
        "--db",
        default=None,
        help="the log: a SQLite file path or any SQLAlchemy URL (default: $SCT_DB or sct.db)",
    )
    p.add_argument(
        "--snapshot-every",
        type=integer_in("events", 0),
        default=20_000,
        metavar="N",
        help="write a snapshot every N logged events (0: only at shutdown; default 20000)",
    )
    p.add_argument(
        "--synchronous",
        choices=("NORMAL", "FULL"),
        default="NORMAL",
        help="SQLite durability: NORMAL survives a process crash, FULL also power loss",
    )
    p.add_argument(
        "--spin-ms",
        type=milliseconds,
        default=SPIN_S * 1000.0,
        metavar="MS",
        help=(
            "after each message, poll for the next one this long before blocking: a closed "
            "loop runs about twice as fast (docs/performance.md); 0 blocks at once "
            f"(default {SPIN_S * 1000.0:g})"
        ),
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help=(
            "refuse to start on a log that holds an event the fold does not take (default: "
            "skip such events with a warning; `sct log info --check` lists them)"
        ),
    )
    p.add_argument(
        "--max-agents",
        type=integer_in("agents", 1),
        default=DEFAULT_LIMITS.max_live_agents,
        metavar="N",
        help=(
            "running agents at most; more runs are refused "
            f"(default {DEFAULT_LIMITS.max_live_agents})"
        ),
    )
    p.add_argument(
        "--abandon-after",
        type=idle_minutes,
        default=DEFAULT_LIMITS.abandon_after_s / 60.0,
        metavar="MIN",
        help=(
            "end a run that sent nothing for MIN minutes (0: never; default "
            f"{DEFAULT_LIMITS.abandon_after_s / 60.0:g})"
        ),
    )
    p.add_argument(
        "--park-after",
        type=idle_minutes,
        default=DEFAULT_LIMITS.idle_after_s / 60.0,
        metavar="MIN",
        help=(
            "an agent idle for MIN minutes leaves memory (a snapshot of it is kept) and comes "
            f"back on its next message (0: never; default {DEFAULT_LIMITS.idle_after_s / 60.0:g})"
        ),
    )
    p.add_argument(
        "--max-memory",
        type=memory_size,
        default=None,
        metavar="SIZE",
        help=(
            "a memory budget (as 2G): while the process holds more, new runs are refused "
            "(counted as 'memory', logged once); running runs go on (default: none)"
        ),
    )
    p.add_argument(
        "--runs-per-key",
        type=number_in("runs a second", 0.0, 1e6, symbol="/s"),
        default=DEFAULT_LIMITS.runs_per_key_s,
        metavar="RATE",
        help=(
            "new runs one agent key may start a second, on average, after a burst of "
            f"{DEFAULT_LIMITS.runs_burst} (0: no limit; default {DEFAULT_LIMITS.runs_per_key_s:g})"
        ),
    )
    p.add_argument(
        "--owner-timeout",
        type=owner_seconds,
        default=OWNER_TIMEOUT_S,
        metavar="S",
        help=(
            "PostgreSQL shards: a service that shows no sign of life for S seconds (hung, "
            "paused) loses its agents to the other shards and stops when it wakes "
            f"(default {OWNER_TIMEOUT_S:g})"
        ),
    )
    p.add_argument(
        "--metrics",
        type=int,
        default=None,
        metavar="PORT",
        help="serve Prometheus metrics on http://127.0.0.1:PORT/metrics (docs/deploy.md)",
    )
    p.add_argument(
        "--belief",
        choices=("window", "bayes"),
        default="window",
        help="the belief over objects: window (Fig. 5, default) or bayes (the swap filter)",
    )
    p.add_argument(
        "--hazard",
        type=number_in("hazard", 0.0, 1.0),
        default=0.1,
        help="bayes belief: the chance per step that the object is swapped, 0 to 1 (0.1)",
    )
    keep = p.add_mutually_exclusive_group()
    keep.add_argument(
        "--retain-days",
        type=number_in("days", 0.0, 1e6),
        default=None,
        metavar="N",
        help=(
            "archive the sealed events older than N days into segment files beside the log "
            "(`sct log archive`), now and then, from a thread of its own (default: keep all)"
        ),
    )
    keep.add_argument(
        "--retain-events",
        type=integer_in("events", 0),
        default=None,
        metavar="N",
        help="archive all but the latest N events (as --retain-days does)",
    )
    p.add_argument(
        "--retain-every",
        type=number_in("minutes", 0.01, 1e6),
        default=60.0,
        metavar="MIN",
        help="minutes between two archive passes of the retention (default 60)",
    )
    p.add_argument(
        "--archive-dir",
        default=None,
        metavar="DIR",
        help="PostgreSQL: the folder of the archive's segments (recorded at the first archive)",
    )
    p.add_argument("--id", default=None, help="service id in its liveliness token")
    p.add_argument("--log-level", choices=LOG_LEVELS, default="info", help="default: info")
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config the service listens on {DEFAULT_ENDPOINT}."
    p.set_defaults(func=run)
