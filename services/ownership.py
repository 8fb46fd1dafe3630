"""Who answers an agent: exactly one service at a time, decided by the database.

Several ``sct serve`` processes (shards) may share one PostgreSQL log.  Each agent is owned by
the one service that holds **a PostgreSQL session-level advisory lock** on the agent, taken
with ``pg_try_advisory_lock`` on the very connection the service appends with.  A service
that does not hold an agent's lock does not fold, log or answer anything of that agent.

Why an advisory lock and not a lease row: PostgreSQL releases the lock itself the moment the
owner's connection ends (a killed process, a lost network), so there is no expiry to choose,
no clock to trust and no heartbeat to write; and because the lock lives on the connection that
appends, an owner that lost its lock has lost the connection it writes with too: it cannot
append (and so cannot answer, since the service logs before it publishes) once another may
own the agent.  The lock key is 64 bits of BLAKE2b of the schema and the agent name (so
tests in separate schemas of one database do not meet); two agents whose keys collide are
simply owned by the same service.

**A hung owner** (SIGSTOP, a stuck thread, a frozen VM) keeps its connection, so it would keep
its locks (and, paused inside a transaction, the events table's lock, which would stop every
shard): the owner's session therefore runs with PostgreSQL's ``idle_session_timeout`` and
``idle_in_transaction_session_timeout`` (the owner timeout, default :data:`OWNER_TIMEOUT_S`),
and the service's worker touches the
connection a quarter of that apart (:meth:`AdvisoryLocks.keepalive`, on its sweep).  A worker
that stops working stops touching it; the server then ends the session, which releases every
lock, and the other services take its agents over.  A process stopped in the middle of
sending a pipeline of statements leaves its session "active" (waiting to read from it), which
no server timeout covers: a service whose claim of an agent keeps failing looks at the
holder's session, and ends it (``pg_terminate_backend``: the same database user, or the
``pg_signal_backend`` role) where it has shown no sign of life for the owner timeout.
**Fencing**: the log's connection must
never be replaced behind the service's back (SQLAlchemy reconnects a broken connection on its
next use, and a fresh connection holds none of the locks), so once the locks are taken the
use of another connection in its place is refused (``SqlLog.pin``); the service stops
(exit 1) instead of answering agents it may no longer own, and its supervisor restarts it.

A service claims an agent only for a message that decodes and that its agent host admits
(services/agent.py), holds at most ``Limits.max_live_agents`` agents, and lets go (a
``pg_advisory_unlock``) of an agent it only looked at, of one that leaves memory, and of the
least recently heard of agent with no running run when it needs room; so a flood of keys
holds no more locks than that bound (docs/deploy.md has the lock table's arithmetic).
A new agent goes to the first service that asks for the lock (both hear its run announcement;
the other one stops trying for :data:`RETRY_S`).  When an owner dies, the adapter's retried
observation reaches the others; the first to take the free lock loads the agent from the
shared log (its snapshot and the events after it) and answers the retry with the action that
was logged, or decides the step that was not.

On SQLite only one service may serve a file: :class:`FileLock` holds an exclusive ``flock``
on ``<log>-service`` beside it for the service's lifetime (the kernel drops it when the
process dies); a second service gets a clear :class:`~sensorimotor.store.errors.LogError`.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import time
from collections.abc import Mapping
from datetime import timedelta
from pathlib import Path
from typing import IO, Any, Protocol

from sct_model.fold import AgentState, Fold
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import now_ms
from sensorimotor.store.replay import replay
from sensorimotor.store.schema import KIND_CODES, STEP_KINDS_MAX
from sensorimotor.store.snapshots import prune_snapshots, save_snapshot, scope_of

log = logging.getLogger("sct.service")

RETRY_S = 0.25
"""How long a service leaves an agent it could not take before it asks again."""
OWNER_TIMEOUT_S = 10.0
"""How long the database waits on an owner's silent connection before it ends the session
(and so frees the owner's agents): PostgreSQL's ``idle_session_timeout`` for that session."""
APPLICATION = "sct-service:"
"""The PostgreSQL ``application_name`` prefix that names an owner by its service id."""


class Ownership(Protocol):
    """The service's view of which agents it owns."""

    def claim(self, agent: str) -> bool:
        """Take ``agent`` if nobody holds it; True when this service owns it now and did
        not before (the caller loads it from the log)."""

    def release(self, agent: str) -> None:
        """Let ``agent`` go (another service may take it now)."""

    def owned(self) -> frozenset[str]:
        """The agents this service owns."""

    def load(
        self, fold: Fold, agent: str, upto: int | None = None
    ) -> dict[tuple[str, str], AgentState]:
        """Every run of ``agent`` as the log holds it (up to seq ``upto``; None: all), for
        ``fold``'s settings."""

    @property
    def heartbeat_s(self) -> float:
        """How often :meth:`keepalive` must run while the service is idle (0: never)."""

    def keepalive(self) -> None:
        """Show the database this owner is alive; raises where its locks may be lost."""

    def orphans(self, silent_s: float) -> list[tuple[str, str, float]]:
        """(run, agent, seconds silent) of open runs silent ``silent_s`` or more of agents
        this service does not own."""


def lock_key(schema: str, agent: str) -> int:
    """The advisory lock key (a signed 64-bit integer) of ``agent`` in ``schema``."""
    digest = hashlib.blake2b(f"{schema}\0{agent}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big", signed=True)


class AdvisoryLocks:
    """:class:`Ownership` by PostgreSQL advisory locks on the log's own connection."""

    def __init__(self, log: SqlLog, service_id: str, timeout_s: float = OWNER_TIMEOUT_S) -> None:
        if log.dialect != "postgresql":
            raise LogError(f"{log.where}: agent ownership by advisory lock needs PostgreSQL")
        if not timeout_s > 0:
            raise LogError(f"owner timeout {timeout_s!r} s; allowed: a number of seconds > 0")
        self.log = log
        self.timeout_s = float(timeout_s)
        self._mine: set[str] = set()
        self._not_now: dict[str, float] = {}
        self._holder_checked: dict[str, float] = {}
        with log.read_tx() as conn:
            conn.exec_driver_sql(
                "SELECT set_config('application_name', %(name)s, false)",
                {"name": f"{APPLICATION}{service_id}"[:63]},
            )
            for setting in ("idle_session_timeout", "idle_in_transaction_session_timeout"):
                conn.exec_driver_sql(  # silent between transactions, or inside one
                    "SELECT set_config(%(name)s, %(ms)s, false)",
                    {"name": setting, "ms": str(max(1, round(self.timeout_s * 1000)))},
                )
            self.schema = str(conn.exec_driver_sql("SELECT current_schema()").scalar())
        log.pin(
            "the connection that held this service's agent locks is gone (the database "
            f"ended it, for instance after {self.timeout_s:g} s without a sign of life: a "
            "hung or paused process); other services may own its agents now, so it answers "
            "none. Start it again to take agents anew"
        )

    @property
    def heartbeat_s(self) -> float:
        return self.timeout_s / 4

    def keepalive(self) -> None:
        try:
            with self.log.read_tx() as conn:
                conn.exec_driver_sql("SELECT 1")
        except Exception:
            self.log.connection_lost = True
            raise

    def claim(self, agent: str) -> bool:
        if agent in self._mine:
            return False
        now = time.monotonic()
        if self._not_now.get(agent, 0.0) > now:
            return False
        key = lock_key(self.schema, agent)
        with self.log.read_tx() as conn:
            got = self._try_lock(conn, key)
            if (
                not got
                and self._check_holder_now(agent, now)
                and self._end_stale_holder(conn, agent, key)
            ):
                got = self._try_lock(conn, key)
        if not got:
            self._not_now[agent] = now + RETRY_S
            return False
        self._not_now.pop(agent, None)
        self._holder_checked.pop(agent, None)
        self._mine.add(agent)
        return True

    @staticmethod
    def _try_lock(conn: Any, key: int) -> bool:
        return bool(
            conn.exec_driver_sql("SELECT pg_try_advisory_lock(%(key)s)", {"key": key}).scalar()
        )

    def _check_holder_now(self, agent: str, now: float) -> bool:
        """Whether to look at who holds ``agent`` (at most every half owner timeout per
        agent, and only once its messages have found it held for that long)."""
        first = self._holder_checked.get(agent)
        if first is None:
            if len(self._holder_checked) >= 100_000:
                self._holder_checked.clear()
            self._holder_checked[agent] = now
            return False
        if now - first < self.timeout_s / 2:
            return False
        self._holder_checked[agent] = now
        return True

    def _end_stale_holder(self, conn: Any, agent: str, key: int) -> bool:
        """End the database session holding ``key`` if it shows no sign of life for the owner
        timeout: idle (the idle timeouts would end it soon anyway) or stopped in the middle of
        sending a pipeline of statements (``ClientRead`` while active), which no timeout of
        the server's covers.  A session running a statement is left alone.  True where one
        was ended (its locks are free now)."""
        row = conn.exec_driver_sql(
            "SELECT a.pid, a.application_name, "
            "extract(epoch FROM now() - a.state_change) FROM pg_locks l "
            "JOIN pg_stat_activity a ON a.pid = l.pid WHERE l.locktype = 'advisory' "
            "AND l.granted AND l.objsubid = 1 "
            "AND ((l.classid::bigint << 32) | l.objid::bigint) = %(key)s "
            "AND a.pid <> pg_backend_pid() AND now() - a.state_change > %(silent)s "
            "AND (a.state <> 'active' OR a.wait_event = 'ClientRead')",
            {"key": key, "silent": timedelta(seconds=self.timeout_s)},
        ).first()
        if row is None:
            return False
        pid, name, silent = int(row[0]), str(row[1]), float(row[2])
        ended = bool(
            conn.exec_driver_sql(
                "SELECT pg_terminate_backend(%(pid)s, 5000)", {"pid": pid}
            ).scalar()
        )
        if ended:
            log.warning(
                "agent %s: its owner %s (database session %d) showed no sign of life for "
                "%.0f s; its session is ended, and this service takes the agent",
                agent,
                name.removeprefix(APPLICATION) or "?",
                pid,
                silent,
            )
        return ended

    def release(self, agent: str) -> None:
        if agent not in self._mine:
            return
        key = lock_key(self.schema, agent)
        with self.log.read_tx() as conn:
            conn.exec_driver_sql("SELECT pg_advisory_unlock(%(key)s)", {"key": key})
        self._mine.discard(agent)

    def owned(self) -> frozenset[str]:
        return frozenset(self._mine)

    def load(
        self, fold: Fold, agent: str, upto: int | None = None
    ) -> dict[tuple[str, str], AgentState]:
        """Every run of ``agent`` as the shared log holds it up to seq ``upto`` (None: all;
        from the agent's snapshot and the events after it), folded with ``fold``'s settings."""
        result = replay(
            self.log,
            histories=fold.histories,
            belief=fold.belief,
            agent=agent,
            upto=upto,
            progress=False,
        )
        return dict(result.fold.agents)

    def orphans(self, silent_s: float) -> list[tuple[str, str, float]]:
        """(run, agent, seconds silent) of every open run (a run event, no end) of an agent
        this service does not own whose last step was logged ``silent_s`` or more ago: a
        run whose owner and robot are both gone, which no service would ever end.  Reads
        the structural rows (partial index) and one index probe per open run."""
        cutoff = now_ms() - silent_s * 1000.0
        with self.log.read_tx() as conn:
            rows = conn.exec_driver_sql(
                "SELECT s.run, s.agent, (SELECT e.at FROM sct_events e WHERE e.stream = s.id "
                "ORDER BY e.ep DESC, e.t DESC LIMIT 1) FROM sct_streams s WHERE s.id IN ("
                f"SELECT stream FROM sct_events WHERE kind >= {STEP_KINDS_MAX + 1} "
                f"GROUP BY stream HAVING bool_or(kind = {KIND_CODES['run']}) "
                f"AND NOT bool_or(kind = {KIND_CODES['end']}))"
            ).all()
        now = now_ms()
        return [
            (str(run), str(agent), (now - float(at)) / 1000.0)
            for run, agent, at in rows
            if at is not None and float(at) <= cutoff and agent not in self._mine
        ]

    def save(
        self, fold: Fold, seq: int, positions: Mapping[tuple[str, str], int] | None = None
    ) -> None:
        """A snapshot of each owned agent alone (scope: the agent), covering the log up to
        ``seq``: a shard's fold is not all of the log, so it never saves one of everything.
        ``positions``: how far each stream is folded (``Committer.positions_for``)."""
        for agent in sorted(self._mine):
            one = Fold(fold.histories, fold.belief)
            one.agents.update({k: st for k, st in fold.agents.items() if k[1] == agent})
            if one.agents:
                save_snapshot(self.log, one, seq, scope=scope_of(None, agent), positions=positions)
        prune_snapshots(self.log, keep=2)


def owners(log: SqlLog, agents: list[str]) -> dict[str, str | None]:
    """Agent -> the id of the service that owns it now (None: nobody), from PostgreSQL's
    lock table; on SQLite every agent is the one service's (None here)."""
    if log.dialect != "postgresql" or not agents:
        return dict.fromkeys(agents)
    with log.read_tx() as conn:
        schema = str(conn.exec_driver_sql("SELECT current_schema()").scalar())
        rows = conn.exec_driver_sql(
            "SELECT (l.classid::bigint << 32) | l.objid::bigint, a.application_name "
            "FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
            "WHERE l.locktype = 'advisory' AND l.granted AND l.objsubid = 1"
        ).all()
    held = {int(key): str(name) for key, name in rows}
    out: dict[str, str | None] = {}
    for agent in agents:
        name = held.get(lock_key(schema, agent))
        out[agent] = name.removeprefix(APPLICATION) if name is not None else None
    return out


class FileLock:
    """One service per SQLite file: an exclusive ``flock`` on ``<path>-service``."""

    def __init__(self, path: str | Path, service_id: str) -> None:
        self.path = Path(f"{path}-service")
        self._file: IO[str] | None = None
        f = self.path.open("a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            f.close()
            raise LogError(
                f"the log {path} is already served by {holder}; one service per SQLite file "
                "(stop that one, or put the log on PostgreSQL to run several services)"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"service {service_id} (pid {os.getpid()})\n")
        f.flush()
        self._file = f

    def close(self) -> None:
        """Let the file go; safe to call twice."""
        if self._file is not None:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def __enter__(self) -> FileLock:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
