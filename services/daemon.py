"""``sct serve``: the SMC service as a long-running daemon.

On start it opens the log and folds the runs that go on (lazily, services/start.py), so a
killed and restarted service continues every run exactly where it was.  On SQLite it serves
the file alone (a second service is refused); on PostgreSQL it is one shard among any number:
it starts with no agent and owns each agent it takes (services/ownership.py), loading the
agent from the shared log as it takes it.  SIGINT and SIGTERM
stop it gracefully: what is queued is handled, a snapshot is written, the zenoh session is
closed, and the exit code is 0.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import signal
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType

from sct_model.belief import BeliefConfig
from sct_model.fold import Fold
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, one_line, open_session
from sensorimotor.services.limits import DEFAULT_LIMITS, Limits
from sensorimotor.services.ownership import OWNER_TIMEOUT_S, AdvisoryLocks, FileLock
from sensorimotor.services.parking import LogParking
from sensorimotor.services.retention import Retainer
from sensorimotor.services.service import MAX_BURST, SPIN_S, SMCService
from sensorimotor.services.start import start
from sensorimotor.store.archiving import Retention
from sensorimotor.store.engine import resolve_url, sqlite_path
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import DEFAULT_BELIEF, ReplayResult
from sensorimotor.store.snapshots import prune_snapshots, save_snapshot

log = logging.getLogger("sct.service")

CHECKPOINT_PAGES = 1_000
"""SQLite: the write-ahead log's pages before a commit copies them into the file (SQLite's own
default; 10,000 made a commit some 20 us cheaper but a power loss could roll back ten times as
many acknowledged steps, docs/store.md "What a crash loses")."""


@dataclass(frozen=True)
class ServeSettings:
    db: str | None = None
    """SQLite path or SQLAlchemy URL of the log (None: ``$SCT_DB`` or ``sct.db``)."""
    bus: BusSettings = field(default_factory=lambda: BusSettings(listen=(DEFAULT_ENDPOINT,)))
    snapshot_every: int = 20_000
    """Events between snapshots (0: only at shutdown)."""
    synchronous: str = "NORMAL"
    service_id: str | None = None
    spin_s: float = SPIN_S
    """How long the worker polls for the next message before it blocks (0: never polls)."""
    strict: bool = False
    """Refuse a log that holds an event the fold does not take (default: skip it, warn)."""
    limits: Limits = DEFAULT_LIMITS
    """What the service accepts and holds (services/limits.py)."""
    owner_timeout_s: float = OWNER_TIMEOUT_S
    """PostgreSQL: seconds without a sign of life after which the database frees this
    service's agents (services/ownership.py)."""
    belief: BeliefConfig = DEFAULT_BELIEF
    """The models' belief (the window belief of Fig. 5 by default; ``bayes``: the swap filter)."""
    max_burst: int = MAX_BURST
    """Messages handled at most before they are committed (group commit; 1: each alone)."""
    pipeline: bool | None = None
    """Commit in the log thread (True, False; None: on PostgreSQL), services/commit.py."""
    retain_days: float | None = None
    """Archive the sealed events older than this many days (services/retention.py; None:
    keep every event in the database)."""
    retain_events: int | None = None
    """Archive all but the latest this many events (None: as ``retain_days`` says)."""
    retain_every_s: float = 3600.0
    """Seconds between two archive passes of the retention."""
    archive_dir: str | None = None
    """PostgreSQL: the archive's folder (a SQLite log keeps it beside its file)."""

    def retention(self) -> Retention | None:
        """What the retention keeps live (None: no retention)."""
        if self.retain_days is None and self.retain_events is None:
            return None
        return Retention(keep_days=self.retain_days, keep_events=self.retain_events)


def main(
    settings: ServeSettings,
    stop: threading.Event | None = None,
    ready: Callable[[SMCService], None] | None = None,
) -> int:
    """Run the service until ``stop`` is set (or SIGINT/SIGTERM); the exit code."""
    stop = stop or threading.Event()
    restore = _install_signals(stop)
    service_id = settings.service_id or uuid.uuid4().hex[:8]
    try:
        with (  # the bus first: a bad zenoh setting leaves no new log behind
            open_session(settings.bus) as session,
            SqlLog.open(settings.db, synchronous=settings.synchronous) as sql_log,  # type: ignore[arg-type]
            contextlib.ExitStack() as held,
        ):
            sql_log.check_writable()  # refused now, not on the first message
            shards = None
            if sql_log.dialect == "postgresql":  # one shard of many: agents as it takes them
                shards = AdvisoryLocks(sql_log, service_id, settings.owner_timeout_s)
                result = ReplayResult(Fold(None, settings.belief), 0, 0, None, True, 0.0)
                gone = []
            else:
                path = sqlite_path(resolve_url(settings.db))
                if path is not None:  # one service per file
                    held.enter_context(FileLock(path, service_id))
                begun = start(sql_log, belief=settings.belief, strict=settings.strict)
                result, gone = begun.result, begun.gone  # lazily: services/start.py
            if not settings.strict:  # rows raw SQL made: skipped as the replay skipped them
                sql_log.on_broken = lambda seq, why: None
            if result.skipped:  # a log written before the write-time rule, or by hand
                seq, why = result.skipped[0]
                log.warning(
                    "log %s: skipped %d event(s) the fold refuses, the first at seq %d: %s "
                    "(`sct log info --check` lists them; `sct serve --strict` refuses the log)",
                    sql_log.where,
                    len(result.skipped),
                    seq,
                    why,
                )
            if shards is not None:
                log.info(
                    "log %s: a shard (service %s); it takes agents as they come, each from the log",
                    sql_log.where,
                    service_id,
                )
            else:
                log.info(
                    "log %s: %d events, resumed from %s in %.2f s (%d run(s) go on; %d in the "
                    "log only, folded when asked for)",
                    sql_log.where,
                    result.last_seq,
                    "a snapshot" if result.snapshot_seq else "the start",
                    result.seconds,
                    len(result.fold.agents),
                    len(gone),
                )

            def snapshot(fold: Fold, seq: int) -> None:
                positions = service.committer.positions_for(fold)  # never hide another's rows
                if shards is not None:  # a shard's fold is not all of the log
                    shards.save(fold, seq, positions)
                    return
                save_snapshot(sql_log, fold, seq, positions=positions)
                prune_snapshots(sql_log, keep=2)

            sql_log.checkpoint_every(CHECKPOINT_PAGES)
            service = SMCService(
                session,
                sql_log,
                result.fold,
                service_id=service_id,
                snapshot_every=settings.snapshot_every,
                snapshot=snapshot,
                spin_s=settings.spin_s,
                limits=settings.limits,
                parking=LogParking(sql_log),
                ownership=shards,
                seen=result.last_seq,  # the fold holds the log up to there
                pipeline=settings.pipeline,
                max_burst=settings.max_burst,
            )
            for run, agent, code, ended in gone:
                service.host.gone.add(run, agent, code, ended=ended)
            # what was loaded at start stays for the service's life: out of the collector's
            # scans, a full collection takes 0.05 ms instead of 7 (bench/bench_pauses.py)
            gc.freeze()
            with service, _retention(settings):
                if ready is not None:
                    ready(service)
                while not stop.wait(0.1):
                    if service.failed is not None:
                        break
            failed = service.failed
            lost = shards is not None and sql_log.connection_lost
        if failed is not None and lost:
            log.error(
                "the service stopped: the database ended its session (after %g s without a "
                "sign of life, a paused or hung process; or the server went away), so other "
                "shards may own its agents now and it answers none. Nothing it acknowledged "
                "is lost; start it again to take agents anew (%s)",
                settings.owner_timeout_s,
                one_line(failed),
            )
            return 1
        if failed is not None:
            log.error(
                "the service stopped: %s. Nothing it acknowledged is lost; fix the log "
                "(free disk space, restore the database) and start it again to resume",
                failed,
            )
            return 1
        log.info("service stopped")
        return 0
    finally:
        restore()


def _retention(settings: ServeSettings) -> contextlib.AbstractContextManager[object]:
    """The retention's archiving thread while the service runs (nothing without one)."""
    keep = settings.retention()
    if keep is None:
        return contextlib.nullcontext()
    return Retainer(settings.db, keep, every_s=settings.retain_every_s, folder=settings.archive_dir)


def _install_signals(stop: threading.Event) -> Callable[[], None]:
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, previous in old.items():
            signal.signal(sig, previous)

    return restore
