"""The SQLAlchemy recorder: append (idempotent, one transaction per batch) and read back.

One :class:`SqlLog` owns one database connection and is used from one thread (the batched
writer of :mod:`sensorimotor.store.writer` gives each writer thread its own).  The hot path is a
driver-level ``executemany`` of plain tuples; streams and labels are interned into small
integers, cached, and the caches only take what a committed transaction wrote.

Concurrency: any number of readers; writers are serialized (SQLite's write lock, taken at
``BEGIN IMMEDIATE``; on PostgreSQL ``LOCK TABLE sct_events IN EXCLUSIVE MODE``, which also makes
seq order equal commit order, so reading "since seq N" never misses a later commit).  One
writer per stream (run, agent): the episode count is cached per stream.
"""

from __future__ import annotations

import contextlib
import functools
from collections import Counter
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, NoReturn

import numpy as np
import numpy.typing as npt
from sqlalchemy import Connection, Engine, bindparam, select, text
from sqlalchemy.engine import URL
from sqlalchemy.exc import DatabaseError, IntegrityError

from sct_model.events import Event
from sensorimotor.store import pgstep, schema
from sensorimotor.store.archive import archived_through, read_archived
from sensorimotor.store.codec import OBS, RUN, EpisodeCounter, encode
from sensorimotor.store.columnrows import RowBlock, column_rows
from sensorimotor.store.engine import (
    WRITE_FLAG,
    Synchronous,
    display_url,
    explain_open_error,
    make_engine,
    probe_sqlite_file,
    readonly_uri,
    resolve_url,
    sqlite_path,
)
from sensorimotor.store.errors import (
    BrokenEvent,
    ConcurrencyConflict,
    ConnectionReplaced,
    LogError,
)
from sensorimotor.store.eventcolumns import EventColumns
from sensorimotor.store.recorder import (
    NO_STREAM,
    Receipt,
    StoredEvent,
    Stream,
    check_episode,
    now_ms,
    stored_from_row,
    streams_of,
)
from sensorimotor.store.sqltext import COLUMNS, STATEMENTS

READ_PAGE = 20_000
_ONE_STATEMENT = 8
_MANY_ROWS = 64
"""Rows per INSERT statement of a large append on SQLite (640 parameters: under the 999
that SQLite before 3.32 allows)."""
_FEW_STREAMS = 64
"""Appends of up to this many events on SQLite may go as one multi-row INSERT."""

_KnownRows = tuple[dict[Stream, int], dict[int, EpisodeCounter], list[tuple[Any, ...]]]
"""A hot path's rows: the streams' ids, their episode counters moved on, the rows."""


@functools.lru_cache(maxsize=2 * _ONE_STATEMENT)
def _insert_rows(insert_one: str, n: int) -> str:
    """The single-row INSERT ... VALUES (?, ...) extended to ``n`` rows."""
    head, values = insert_one.rsplit(" VALUES ", 1)
    return f"{head} VALUES {', '.join([values] * n)}"


_ONE_TRIP = "sct_append_step"
"""The name of the one-trip append's statement, prepared on each PostgreSQL connection."""


@functools.lru_cache(maxsize=_ONE_STATEMENT)
def _insert_if_at(insert_one: str, n: int) -> str:
    """The single-row INSERT ... VALUES (?, ...) for ``n`` rows that stores them only while
    a stream's last seq is a given one (two more parameters: the stream, the seq)."""
    head, values = insert_one.rsplit(" VALUES ", 1)
    return (
        f"{head} SELECT * FROM (VALUES {', '.join([values] * n)}) "
        "WHERE coalesce((SELECT max(seq) FROM sct_events WHERE stream = ?), 0) = ?"
    )


def _column_arrays(rows: list[tuple[Any, ...]]) -> list[Any]:
    """The rows as one array per column for :attr:`Statements.insert_columns`: the integer
    columns as PostgreSQL array literals (cheaper to send than lists the driver adapts), the
    payloads as a list where some are text (the driver quotes them)."""
    columns = list(zip(*rows, strict=True))
    arrays: list[Any] = ["{" + ",".join(map(str, column)) + "}" for column in columns[:-1]]
    payloads = columns[-1]
    if any(p is not None for p in payloads):
        arrays.append(list(payloads))
    else:
        arrays.append("{" + ",".join(["NULL"] * len(payloads)) + "}")
    return arrays


class SqlLog:
    """The event log in a SQL database (SQLite file by default, PostgreSQL alike)."""

    def __init__(self, engine: Engine, where: str) -> None:
        self.engine = engine
        self.where = where
        self.dialect = engine.dialect.name
        self._sql = STATEMENTS[self.dialect]
        self._db_error: type[Exception] = engine.dialect.loaded_dbapi.DatabaseError
        self._conn: Connection | None = engine.connect()
        self.readonly_uri: str | None = None
        """The URI of a SQLite file opened read-only (None: opened to write)."""
        self._streams: dict[tuple[str, str], int] = {}
        self._pinned: Any | None = None
        self._pinned_why = ""
        self.connection_lost = False
        """Set when an append found the database connection gone (the server ended it)."""
        self.on_broken: Callable[[int, str], None] | None = None
        """Where set, :meth:`read` hands it (seq, why) of each stored row that makes no event
        (:class:`BrokenEvent`: raw SQL) and goes on; else reading such a row raises."""
        self._stream_names: dict[int, tuple[str, str]] = {}
        self._labels: dict[str, int] = {}
        self._label_names: dict[int, str] = {}
        self._episodes: dict[int, EpisodeCounter] = {}
        self._heads: dict[int, int] = {}
        """Stream id -> the seq of its last row as this log last saw it (an episode count
        cached while another writer moved the stream is reloaded)."""
        self._one_trip_step: pgstep.PreparedStep | None = None
        self._indexed = False

    @classmethod
    def open(
        cls,
        db: str | URL | None = None,
        *,
        create: bool = True,
        synchronous: Synchronous = "NORMAL",
        readonly: bool = False,
        follow: bool = False,
    ) -> SqlLog:
        """Open the log at ``db`` (path or URL; None: ``$SCT_DB`` or ``sct.db``).

        ``create``: make a new log where there is none (else :class:`LogError`).  A file that is not
        an sct log, is corrupt or has a newer layout is refused and left untouched. ``readonly``: an
        existing SQLite file is read through read-only connections that make no files beside it
        (:func:`~sensorimotor.store.engine.readonly_uri`; ``follow``: a reader that waits for
        another writer's rows)."""
        url = db if isinstance(db, URL) else resolve_url(db)
        where = display_url(url)
        path = sqlite_path(url)
        if path is not None:
            probe_sqlite_file(path, create and not readonly)
        uri = readonly_uri(path, follow) if readonly and path is not None else None
        engine = make_engine(url, synchronous, readonly=uri)
        try:
            log = cls(engine, where)
            log.readonly_uri = uri
            log._prepare(create)
        except DatabaseError as exc:  # not reachable, not allowed, or not openable
            engine.dispose()
            raise explain_open_error(url, exc) from None
        except BaseException:
            engine.dispose()
            raise
        return log

    def check_writable(self) -> None:
        """Raise :class:`LogError` unless this log can be written (a read-only file, folder
        or database user is refused here, before a service reports that it is up)."""

        class _Probe(Exception):
            pass

        try:
            with self.write_tx(lock_events=False) as conn:
                conn.exec_driver_sql("UPDATE sct_meta SET value = value")
                raise _Probe
        except _Probe:
            return
        except DatabaseError as exc:
            url = self.engine.url
            raise explain_open_error(url, exc) from None

    def checkpoint_every(self, pages: int) -> None:
        """(SQLite.) Let the write-ahead log grow to ``pages`` pages before a commit copies it
        into the database file (SQLite's default: 1000).  Each such checkpoint waits for two
        disk flushes in the commit that runs it; a long-running writer (the service) has
        fewer and longer ones.  What a commit makes durable is the same."""
        if self.dialect == "sqlite":
            self._dbapi().execute(f"PRAGMA wal_autocheckpoint = {int(pages)}")

    # -- transactions -------------------------------------------------------------------
    @property
    def conn(self) -> Connection:
        if self._conn is None:
            raise LogError(f"{self.where}: the log is closed")
        return self._conn

    @contextmanager
    def read_tx(self) -> Iterator[Connection]:
        """A read transaction: one consistent snapshot of the log."""
        conn = self.conn
        with _guard(self.where), conn.begin():
            self._check_pinned()
            yield conn

    @contextmanager
    def write_tx(self, lock_events: bool = True) -> Iterator[Connection]:
        """A write transaction.  On SQLite it holds the database's write lock until it
        commits; on PostgreSQL, with ``lock_events``, the events table's exclusive lock."""
        conn = self.conn
        conn.info[WRITE_FLAG] = True
        try:
            with _guard(self.where), conn.begin():
                conn.info[WRITE_FLAG] = False
                self._check_pinned()
                if lock_events and self.dialect == "postgresql":
                    conn.exec_driver_sql("LOCK TABLE sct_events IN EXCLUSIVE MODE")
                yield conn
        finally:
            conn.info[WRITE_FLAG] = False

    def _prepare(self, create: bool) -> None:
        with self.read_tx() as conn:
            present = schema.has_log(conn)
        if not present:
            if not create:
                raise LogError(f"no sct event log at {self.where}")
            with self.write_tx(lock_events=False) as conn:
                if self.dialect == "postgresql":
                    conn.exec_driver_sql("SELECT pg_advisory_xact_lock(727465)")
                if not schema.has_log(conn):
                    schema.create_log(conn)
        with self.read_tx() as conn:
            schema.check_layout(conn, self.where)

    # -- append -------------------------------------------------------------------------
    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        """Store ``events`` in one transaction, in order; duplicates of stored events (same
        idempotency key, see docs/store.md) are skipped.  All or nothing.

        ``expected``: the position (seq of the last event, :data:`NO_STREAM` for none) the
        writer expects of each stream of the batch; checked under the write lock in the same
        transaction, so that a writer whose streams moved meanwhile gets
        :class:`ConcurrencyConflict` and stores nothing (the write discipline)."""
        if self._indexed and self.dialect == "sqlite" and 0 < len(events) <= _ONE_STATEMENT:
            receipt = self._append_known(events, expected)
            if receipt is not None:
                return receipt
        if self._indexed and events and self._sql.insert_columns_if_at is not None:
            receipt = self._append_known_columns(events, expected)
            if receipt is not None:
                return receipt
        streams = streams_of(events, expected)
        if not events and expected is None:
            return Receipt(0, 0, self.last_seq())
        return self._write(streams, expected, len(events), lambda place: place.rows_of(events))

    def append_columns(
        self,
        batch: EventColumns,
        new: npt.NDArray[np.bool_],
        *,
        expected: Mapping[Stream, int] | None = None,
    ) -> Receipt:
        """:meth:`append` of the events of the rows ``new`` (a mask) of ``batch``: the same
        rows stored, made from the columns (:func:`~sensorimotor.store.columnrows.column_rows`)."""
        at = np.flatnonzero(new)
        named = [batch.streams[s] for s in dict.fromkeys(batch.stream[at].tolist())]
        streams = _with_expected(named, expected)
        if not len(at) and expected is None:
            return Receipt(0, 0, self.last_seq())
        return self._write(streams, expected, len(at), lambda p: column_rows(p, batch, at))

    def _write(
        self,
        streams: list[Stream],
        expected: Mapping[Stream, int] | None,
        n: int,
        make: Callable[[_Placing], list[tuple[Any, ...]] | RowBlock],
    ) -> Receipt:
        """The transaction of :meth:`append` of ``n`` events of ``streams``, whose rows
        ``make`` makes (with the ids and episode counts of the transaction)."""
        self._ensure_stream_index()
        sql = self._sql
        dbapi = self._dbapi()
        cur = dbapi.cursor()
        heads: dict[int, int] = {}
        try:
            # on PostgreSQL the lock and the look at the streams go in one round trip
            with dbapi.pipeline() if sql.heads is not None else contextlib.nullcontext():
                cur.execute(sql.begin_write)  # the write lock, until COMMIT
                sids = self._find_streams(cur, streams)
                preceding = self._look(cur, [sid for sid in sids.values() if sid], heads)
            for known, head in heads.items():
                if head != self._heads.get(known):  # another writer's rows: the episode
                    self._episodes.pop(known, None)  # count cached is stale
            if expected is not None:
                conflicts: dict[Stream, tuple[int, int]] = {}
                for name, want in expected.items():
                    found = sids[name]
                    got = NO_STREAM if found is None else heads[found]
                    if got != want:
                        conflicts[name] = (want, got)
                if conflicts:
                    raise ConcurrencyConflict(conflicts, preceding)
            place = _Placing(self, cur, sids)
            stored, moved = self._insert(dbapi, cur, make(place), preceding)
            if self.dialect == "sqlite":
                cur.execute(sql.commit)
            else:
                dbapi.commit()
        except BaseException as exc:
            self._rollback(dbapi, cur)
            if isinstance(exc, self._db_error):
                self._raise_as_log_error(exc)
            raise
        finally:
            cur.close()
        for name, sid in place.new_streams.items():
            sids[name] = sid
        for name, found in sids.items():  # committed: the caches may take it now
            if found is not None:
                self._streams[name] = found
                self._stream_names[found] = name
        for label, lid in place.new_labels.items():
            self._labels[label] = lid
            self._label_names[lid] = label
        for sid, counter in place.episodes.items():
            if sid in place.restarted:  # numbered afresh from a run event: reload when next
                self._episodes.pop(sid, None)  # needed
            else:
                self._episodes[sid] = counter
        heads.update(moved)
        self._heads.update(heads)
        positions = {
            name: NO_STREAM if sid is None else heads.get(sid, NO_STREAM)
            for name, sid in sids.items()
        }
        last = max([preceding, *moved.values()])
        return Receipt(stored, n - stored, last, positions, preceding)

    def _known_rows(self, events: Sequence[Event]) -> _KnownRows | None:
        """The rows of ``events`` where every stream, label and episode count is known to
        this log (the hot paths' one encoding): the streams' ids, their episode counters moved
        on by the rows, and the rows; None where something is not known yet."""
        sids: dict[Stream, int] = {}
        counters: dict[int, EpisodeCounter] = {}
        at = now_ms()
        rows: list[tuple[Any, ...]] = []
        for event in events:
            name = (event.run, event.agent)
            sid = sids.get(name)
            if sid is None:
                sid = self._streams.get(name)
                cached = None if sid is None else self._episodes.get(sid)
                if sid is None or cached is None or sid not in self._heads:
                    return None
                sids[name] = sid
                counters[sid] = cached.copy()
            parts = encode(event)
            if parts.kind == RUN:
                return None
            lid = 0
            if parts.label is not None:
                lid = self._labels.get(parts.label, 0)
                if not lid:
                    return None
            ep = counters[sid].place(parts.kind, parts.t, (parts.x, lid, parts.dig))
            check_episode(event, ep)
            row = (sid, ep, parts.kind, parts.v, parts.t, parts.x, lid, parts.dig, at)
            rows.append((*row, parts.payload))
        return sids, counters, rows

    def _append_known(
        self, events: Sequence[Event], expected: Mapping[Stream, int] | None
    ) -> Receipt | None:
        """The hot path (an observation and its action of one stream): where the stream,
        its labels, its episode count and its position are known, one INSERT in autocommit
        mode, which SQLite applies all or nothing, and only while the stream is where this
        log last saw it (and where ``expected`` says): no BEGIN, COMMIT or position query
        round trips.  None where it stored nothing (duplicates, another writer's rows, or
        something not known yet): the general path then does the work and the check."""
        known = self._known_rows(events)
        if known is None or len(known[0]) != 1:
            return None
        sids, counters, rows = known
        ((name, sid),) = sids.items()
        head = self._heads[sid]
        if expected is not None and (len(expected) != 1 or expected.get(name) != head):
            return None
        values = [value for row in rows for value in row]
        cur = self._dbapi().cursor()
        try:
            cur.execute(_insert_if_at(self._sql.insert_event, len(events)), [*values, sid, head])
            stored = max(int(cur.rowcount), 0)
            last = int(cur.lastrowid or 0)
        except self._db_error as exc:
            self._raise_as_log_error(exc)
        finally:
            cur.close()
        if not stored:
            return None
        self._episodes[sid] = counters[sid]
        self._heads[sid] = last
        # one statement under the write lock: its rows are numbered on from the last one
        return Receipt(stored, len(events) - stored, last, {name: last}, last - stored)

    def _append_known_columns(
        self, events: Sequence[Event], expected: Mapping[Stream, int] | None
    ) -> Receipt | None:
        """The hot path on PostgreSQL (a step's events, or a burst of many streams'): where
        every stream, label, episode count and position is known, the transaction goes in
        one round trip: the table lock and one prepared INSERT of column arrays that stores
        the rows only while every stream is where this log last saw it (and where
        ``expected`` says), as one message and one transaction
        (:mod:`~sensorimotor.store.pgstep`).  None where it stored nothing (duplicates,
        another writer's rows, something not known yet): the general path then does the
        work and the check."""
        known = self._known_rows(events)
        if known is None:
            return None
        sids, counters, rows = known
        heads = {sid: self._heads[sid] for sid in sids.values()}
        if expected is not None and (
            len(expected) != len(sids)
            or any(expected.get(name) != heads[sid] for name, sid in sids.items())
        ):
            return None
        from psycopg.pq import TransactionStatus  # (the PostgreSQL driver, an optional extra)

        dbapi = self._dbapi()
        if dbapi.info.transaction_status != TransactionStatus.IDLE:
            return None  # inside a caller's transaction: the general path
        columns = list(zip(*rows, strict=True))
        literals = [pgstep.int_array(list(heads)), pgstep.int_array(list(heads.values()))]
        literals += [pgstep.int_array(column) for column in columns[:-1]]
        literals.append(pgstep.text_array(dbapi, columns[-1]))
        try:  # one message, one transaction, the values as literals: one round trip
            answer = self._one_trip().run(dbapi, literals)
        except BaseException as exc:
            self._rollback(dbapi, None)
            if isinstance(exc, self._db_error):
                self._raise_as_log_error(exc)
            raise
        grouped = [tuple(int(v or 0) for v in row) for row in answer]
        (held, preceding), moved = (0, 0), {}
        for sid, n, last in grouped:
            if int(sid):
                moved[int(sid)] = (int(n), int(last))
            else:
                held, preceding = int(n), int(last)
        stored = sum(n for n, _last in moved.values())
        if not held or not stored:
            return None
        per_stream = Counter(row[0] for row in rows)
        for sid, counter in counters.items():
            if moved.get(sid, (0, 0))[0] == per_stream[sid]:
                self._episodes[sid] = counter
            else:  # duplicates among its events: counted afresh from the log when next needed
                self._episodes.pop(sid, None)
        for sid, (_n, last) in moved.items():
            self._heads[sid] = last
        positions = {name: self._heads[sid] for name, sid in sids.items()}
        last_seq = max(last for _n, last in moved.values())
        return Receipt(stored, len(events) - stored, last_seq, positions, preceding)

    def _one_trip(self) -> pgstep.PreparedStep:
        """:meth:`_append_known_columns`' transaction: the lock and the prepared INSERT
        (made again where the statements changed)."""
        sql = self._sql
        step = self._one_trip_step
        if step is None or step.body != sql.insert_columns_if_at:
            step = pgstep.PreparedStep(_ONE_TRIP, sql.begin_write, str(sql.insert_columns_if_at))
            self._one_trip_step = step
        return step

    def _look(self, cur: Any, sids: list[int], heads: dict[int, int]) -> int:
        """Put the position of each of ``sids`` into ``heads``; the log's last seq."""
        sql = self._sql
        if sql.heads is not None:
            cur.execute(sql.heads, ("{" + ",".join(map(str, sids)) + "}",))
            rows = cur.fetchall()
            heads.update({int(sid): int(head or 0) for sid, head in rows if sid})
            return max([int(head or 0) for sid, head in rows if not sid] or [0])
        for sid in sids:
            cur.execute(sql.stream_head, (sid,))
            heads[sid] = int(cur.fetchone()[0] or 0)
        cur.execute(sql.max_seq)
        return int(cur.fetchone()[0] or 0)

    def _find_streams(self, cur: Any, streams: Sequence[Stream]) -> dict[Stream, int | None]:
        """The id of each stream (None: not in the log)."""
        out: dict[Stream, int | None] = {}
        for name in streams:
            sid = self._streams.get(name)
            if sid is None:
                cur.execute(self._sql.select_stream, name)
                found = cur.fetchone()
                sid = None if found is None else int(found[0])
            out[name] = sid
        return out

    def _insert(
        self, dbapi: Any, cur: Any, rows: list[tuple[Any, ...]] | RowBlock, preceding: int
    ) -> tuple[int, dict[int, int]]:
        """Insert ``rows`` (in the write transaction): the number stored, and stream id ->
        the seq of its last row stored now."""
        sql = self._sql
        if not len(rows):
            return 0, {}
        if isinstance(rows, list) and self.dialect == "sqlite" and len(rows) <= _ONE_STATEMENT:
            # a few rows (an observation and its action): one multi-row INSERT; where all
            # went in and are of one stream, the seq of its last is the rowid
            values = [v for row in rows for v in row]
            cur.execute(_insert_rows(sql.insert_event, len(rows)), values)
            stored = max(int(cur.rowcount), 0)
            if stored == len(rows) and len({row[0] for row in rows}) == 1:
                return stored, {int(rows[0][0]): int(cur.lastrowid)}
            return stored, self._moved(cur, preceding) if stored else {}
        if sql.insert_columns is not None:
            # one statement (an array per column) instead of a round of one per row
            arrays = _block_arrays(rows) if isinstance(rows, RowBlock) else _column_arrays(rows)
            cur.execute(sql.insert_columns, arrays)
            grouped = cur.fetchall()
            return sum(int(n) for _s, n, _l in grouped), {int(s): int(m) for s, _n, m in grouped}
        # statements of _MANY_ROWS rows each: fewer rounds through the driver; rows with
        # no payload (of a block) with it NULL, not a parameter each
        stored = 0
        for part, payload in _stretches(rows):
            insert = sql.insert_event if payload else _without_payload(sql.insert_event)
            full, rest = _sqlite_chunks(part)
            if full:
                cur.executemany(_insert_rows(insert, _MANY_ROWS), full)
                stored += max(int(cur.rowcount), 0)
            if rest:
                cur.execute(_insert_rows(insert, len(part) % _MANY_ROWS), rest)
                stored += max(int(cur.rowcount), 0)
        if stored < len(rows):
            return stored, self._moved(cur, preceding) if stored else {}
        cur.execute(sql.max_seq)
        if int(cur.fetchone()[0]) != preceding + stored:  # pragma: no cover - not SQLite's way
            return stored, self._moved(cur, preceding)
        # every row went in, numbered on from the last seq: row i is seq preceding + 1 + i
        return stored, _last_seqs(rows, preceding)

    def _moved(self, cur: Any, preceding: int) -> dict[int, int]:
        """Stream id -> seq of its last row, of the rows stored after ``preceding`` (the
        rows of this transaction: it holds the write lock)."""
        cur.execute(self._sql.moved, (preceding,))
        return {int(sid): int(last) for sid, last in cur.fetchall()}

    def _ensure_stream_index(self) -> None:
        """Make the index that finds a stream's position (its last seq) where the log has
        none yet (a log made by an older sct): once, at this log's first append."""
        if self._indexed:
            return
        with self.read_tx() as conn:
            present = schema.has_stream_index(conn)
        if not present:
            with self.write_tx() as conn:
                schema.create_stream_index(conn)
        self._indexed = True

    def positions(
        self, upto: int | None = None, streams: Sequence[Stream] | None = None
    ) -> dict[Stream, int]:
        """The position of each stream of the log (or of ``streams``) as of seq ``upto``
        (None: now): the seq of its last event at or before ``upto``; a stream with none is
        left out.  One index look per stream."""
        with self.read_tx() as conn:
            names = self.stream_names(conn)
            if streams is not None:
                wanted = set(streams)
                names = {sid: name for sid, name in names.items() if name in wanted}
            if not names:
                return {}
            bound = "" if upto is None else " AND e.seq <= :upto"
            if len(names) <= _FEW_STREAMS:  # a look for each, not one for every stream
                one = text(f"SELECT max(e.seq) FROM sct_events e WHERE e.stream = :sid{bound}")
                out: dict[Stream, int] = {}
                for sid, name in names.items():
                    params: dict[str, Any] = {"sid": sid}
                    if upto is not None:
                        params["upto"] = int(upto)
                    head = conn.execute(one, params).scalar()
                    if head is not None:
                        out[name] = int(head)
                return out
            rows = conn.execute(
                text(
                    "SELECT s.id, (SELECT max(e.seq) FROM sct_events e WHERE e.stream = s.id"
                    f"{bound}) FROM sct_streams s"
                ),
                {} if upto is None else {"upto": int(upto)},
            ).all()
        return {
            names[int(sid)]: int(head)
            for sid, head in rows
            if head is not None and int(sid) in names
        }

    def _raise_as_log_error(self, exc: BaseException) -> NoReturn:
        """Raise a database error as the :class:`LogError` that says what it means."""
        error = _as_log_error(self.where, exc)
        if error is not exc:
            raise error from None
        raise exc

    def _dbapi(self) -> Any:
        """The driver's own connection under our SQLAlchemy connection (the pinned one)."""
        return self._check_pinned()

    def pin(self, why: str) -> None:
        """From now on this log works on its present database connection only: where it is
        gone (SQLAlchemy would reconnect on the next use), every read and write raises
        :class:`ConnectionReplaced` with ``why`` (and :attr:`connection_lost` is set).  A
        PostgreSQL shard pins its log: its agents' locks live on that connection.  Other
        connections of the engine (a replay's reader) are not concerned."""
        self._pinned = self.conn.connection.driver_connection
        self._pinned_why = why

    def _check_pinned(self) -> Any:
        """The driver's connection; :class:`ConnectionReplaced` where it is not the pinned one."""
        dbapi = self.conn.connection.driver_connection
        if self._pinned is None or dbapi is self._pinned:
            return dbapi
        self.connection_lost = True
        raise ConnectionReplaced(f"{self.where}: {self._pinned_why}")

    def _rollback(self, dbapi: Any, cur: Any) -> None:
        try:
            if self.dialect == "sqlite":
                if dbapi.in_transaction:
                    cur.execute(self._sql.rollback)
            else:
                dbapi.rollback()
        except self._db_error:  # the connection is gone
            pass
        if getattr(dbapi, "broken", False) or getattr(dbapi, "closed", False):
            # used under SQLAlchemy's feet: tell it, so that it neither resets the dead
            # connection when it is returned nor reuses it (its next use reconnects)
            self.connection_lost = True
            self.conn.invalidate()

    @staticmethod
    def _intern(cur: Any, insert: str, find: str, values: tuple[str, ...]) -> int:
        cur.execute(insert, values)
        cur.execute(find, values)
        return int(cur.fetchone()[0])

    def _episode_counter(self, cur: Any, sid: int) -> EpisodeCounter:
        """The stored state of a stream's episode count (cached once known)."""
        cached = self._episodes.get(sid)
        if cached is not None:
            return cached
        cur.execute(self._sql.max_ep, (sid,))
        ep = cur.fetchone()[0]
        if ep is None or int(ep) == 0:
            return EpisodeCounter(0, None)
        cur.execute(self._sql.progressed, (sid, int(ep), OBS))
        if cur.fetchone() is not None:
            return EpisodeCounter(int(ep), None)
        cur.execute(self._sql.opening, (sid, int(ep), OBS))
        row = cur.fetchone()
        opening = None if row is None else (int(row[0]), int(row[1]), int(row[2]))
        return EpisodeCounter(int(ep), opening)

    @staticmethod
    def _max_seq(conn: Connection) -> int:
        return int(conn.exec_driver_sql("SELECT max(seq) FROM sct_events").scalar() or 0)

    # -- read ---------------------------------------------------------------------------
    def last_seq(self) -> int:
        with self.read_tx() as conn:
            return self._max_seq(conn)

    def stream_names(self, conn: Connection | None = None) -> dict[int, tuple[str, str]]:
        """Stream id -> (run, agent), fresh from the database."""
        if conn is None:
            with self.read_tx() as c:
                return self.stream_names(c)
        rows = conn.execute(
            select(schema.streams.c.id, schema.streams.c.run, schema.streams.c.agent)
        )
        self._stream_names = {int(i): (str(r), str(a)) for i, r, a in rows}
        return dict(self._stream_names)

    def label_names(self, conn: Connection | None = None) -> dict[int, str]:
        """Label id -> label, fresh from the database."""
        if conn is None:
            with self.read_tx() as c:
                return self.label_names(c)
        rows = conn.execute(select(schema.labels.c.id, schema.labels.c.label))
        self._label_names = {int(i): str(label) for i, label in rows}
        return dict(self._label_names)

    def select_streams(
        self,
        conn: Connection,
        run: str | None,
        agent: str | None,
        streams: Collection[tuple[str, str]] | None = None,
    ) -> list[int] | None:
        """Ids of the streams of ``run`` / ``agent`` and, where ``streams`` is given, among
        those (run, agent) pairs (None: no filter, all streams)."""
        if run is None and agent is None and streams is None:
            return None
        among = None if streams is None else set(streams)
        return sorted(
            sid
            for sid, (r, a) in self.stream_names(conn).items()
            if (run is None or r == run)
            and (agent is None or a == agent)
            and (among is None or (r, a) in among)
        )

    def read(
        self,
        since: int = 0,
        upto: int | None = None,
        *,
        run: str | None = None,
        agent: str | None = None,
        streams: Collection[tuple[str, str]] | None = None,
        on_broken: Callable[[int, str], None] | None = None,
    ) -> Iterator[StoredEvent]:
        """Events with ``since < seq <= upto`` in seq order (upcast to the current schema
        version), optionally of one run and/or agent and/or among the (run, agent) pairs
        ``streams``; read in pages of ``READ_PAGE``.  A row
        that makes no event raises :class:`BrokenEvent`, unless ``on_broken`` (or the log's
        :attr:`on_broken`) is given: it gets (seq, why) and the row is skipped."""
        skip = on_broken or self.on_broken
        with self.read_tx() as conn:
            wanted = self.select_streams(conn, run, agent, streams)
            last = self._max_seq(conn)
            names = self.stream_names(conn)
            labels = self.label_names(conn)
        if wanted == []:
            return
        limit = last if upto is None else min(upto, last)
        sql = (
            "SELECT seq, stream, kind, v, t, x, label, payload, ep FROM sct_events "
            "WHERE seq > :lo AND seq <= :hi"
            + (" AND stream IN :streams" if wanted is not None else "")
            + " ORDER BY seq LIMIT :n"
        )
        stmt = text(sql)
        if wanted is not None:
            stmt = stmt.bindparams(bindparam("streams", expanding=True))
        position = since
        while position < limit:
            params: dict[str, Any] = {"lo": position, "hi": limit, "n": READ_PAGE}
            if wanted is not None:
                params["streams"] = wanted
            with self.read_tx() as conn:
                archived = archived_through(conn)  # the rows up to it are in the archive
                page = conn.execute(stmt, params).all() if archived <= position else []
            if archived > position:
                position = yield from read_archived(
                    self, position, min(archived, limit), wanted, skip
                )
                continue
                if any(int(row[1]) not in names for row in page):
                    names = self.stream_names(conn)
                if any(int(row[6]) and int(row[6]) not in labels for row in page):
                    labels = self.label_names(conn)
            if not page:
                return
            for row in page:
                try:
                    stored = stored_from_row(row, names, labels)
                except BrokenEvent as exc:
                    if skip is None:
                        raise
                    seq = int(row[0])
                    skip(seq, str(exc).removeprefix(f"event seq {seq}: "))
                    continue
                yield stored
            position = int(page[-1][0])

    # -- lifetime -----------------------------------------------------------------------
    def close(self) -> None:
        """Close the connection and the engine; safe to call twice."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
            self.engine.dispose()

    def __enter__(self) -> SqlLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class _Placing:
    """The ids and episode counts an append's rows take, within its transaction
    (:class:`~sensorimotor.store.columnrows.Placer`); the caches take them once committed."""

    def __init__(self, log: SqlLog, cur: Any, sids: Mapping[Stream, int | None]) -> None:
        self.log = log
        self.cur = cur
        self.sids = sids
        self.at = now_ms()
        self.new_streams: dict[Stream, int] = {}
        self.new_labels: dict[str, int] = {}
        self.episodes: dict[int, EpisodeCounter] = {}
        self.restarted: set[int] = set()

    def stream_id(self, name: Stream) -> int:
        sid = self.sids.get(name) or self.new_streams.get(name)
        if sid is None:
            sql = self.log._sql
            sid = self.new_streams[name] = self.log._intern(
                self.cur, sql.insert_stream, sql.select_stream, name
            )
        return sid

    def label_id(self, label: str) -> int:
        lid = self.log._labels.get(label) or self.new_labels.get(label) or 0
        if not lid:
            sql = self.log._sql
            lid = self.new_labels[label] = self.log._intern(
                self.cur, sql.insert_label, sql.select_label, (label,)
            )
        return lid

    def counter(self, sid: int) -> EpisodeCounter:
        counter = self.episodes.get(sid)
        if counter is None:
            counter = self.episodes[sid] = self.log._episode_counter(self.cur, sid).copy()
        return counter

    def rows_of(self, events: Sequence[Event]) -> list[tuple[Any, ...]]:
        """The rows of ``events``, in order."""
        rows: list[tuple[Any, ...]] = []
        at = self.at
        for event in events:
            parts = encode(event)
            sid = self.stream_id((event.run, event.agent))
            label = parts.label
            lid = 0 if label is None else self.label_id(label)
            ep = self.counter(sid).place(parts.kind, parts.t, (parts.x, lid, parts.dig))
            check_episode(event, ep)
            if parts.kind == RUN:
                self.restarted.add(sid)
            row = (sid, ep, parts.kind, parts.v, parts.t, parts.x, lid, parts.dig, at)
            rows.append((*row, parts.payload))
        return rows


def _with_expected(streams: list[Stream], expected: Mapping[Stream, int] | None) -> list[Stream]:
    """``streams`` and those of ``expected`` (:func:`~sensorimotor.store.recorder.streams_of`
    of a batch of ``streams``)."""
    out = dict.fromkeys(streams)
    if expected is not None:
        missing = [s for s in out if s not in expected]
        if missing:
            run, agent = missing[0]
            raise ValueError(
                f"the append names no expected position for run {run!r}, agent {agent!r} "
                "(name every stream of the batch, NO_STREAM for a new one)"
            )
        out.update(dict.fromkeys(expected))
    return list(out)


def _stretches(
    rows: list[tuple[Any, ...]] | RowBlock,
) -> Iterator[tuple[list[tuple[Any, ...]] | RowBlock, bool]]:
    """``rows`` in order as stretches, and whether a stretch's rows carry their payload (a
    block's rows with no payload leave it out: :func:`_without_payload`)."""
    if not isinstance(rows, RowBlock):
        yield rows, True
        return
    if rows.payloads is None:
        yield RowBlock(rows.ints, None), False
        return
    some = np.fromiter((p is not None for p in rows.payloads), dtype=np.bool_, count=len(rows))
    ends = [*(np.flatnonzero(some[1:] != some[:-1]) + 1).tolist(), len(rows)]
    if len(ends) > 2 + len(rows) // (4 * _MANY_ROWS):  # short stretches (payloads here and
        yield rows, True  # there, as a pusher's raw values): all as they are
        return
    start = 0
    for end in ends:
        part = slice(start, end)
        if some[start]:
            yield RowBlock(rows.ints[part], rows.payloads[part]), True
        else:
            yield RowBlock(rows.ints[part], None), False
        start = end


def _sqlite_chunks(rows: list[tuple[Any, ...]] | RowBlock) -> tuple[list[list[Any]], list[Any]]:
    """The values of ``rows`` for statements of :data:`_MANY_ROWS` rows: one list per full
    statement, and the values of the rows left over (of a block with no payloads, without
    them)."""
    whole = len(rows) // _MANY_ROWS * _MANY_ROWS
    if isinstance(rows, RowBlock):
        table: npt.NDArray[Any] = rows.ints
        if rows.payloads is not None:
            table = np.empty((len(rows), len(COLUMNS)), dtype=object)
            table[:, :-1] = rows.ints
            table[:, -1] = rows.payloads
        full = table[:whole].reshape(-1, table.shape[1] * _MANY_ROWS).tolist()
        return full, table[whole:].ravel().tolist()
    full = [
        [v for row in rows[i : i + _MANY_ROWS] for v in row] for i in range(0, whole, _MANY_ROWS)
    ]
    return full, [v for row in rows[whole:] for v in row]


def _without_payload(insert_one: str) -> str:
    """The single-row INSERT of :data:`COLUMNS` with the payload NULL, not a parameter."""
    head, values = insert_one.rsplit(", ?)", 1)
    return f"{head}, NULL){values}"


def _last_seqs(rows: list[tuple[Any, ...]] | RowBlock, preceding: int) -> dict[int, int]:
    """Stream id -> the seq of its last row, where row i of ``rows`` is seq
    ``preceding + 1 + i``."""
    if isinstance(rows, RowBlock):
        sids = rows.ints[:, 0]
        distinct, last = np.unique(sids[::-1], return_index=True)
        return {int(s): preceding + len(sids) - int(i) for s, i in zip(distinct, last, strict=True)}
    return {int(row[0]): preceding + 1 + i for i, row in enumerate(rows)}


def _block_arrays(rows: RowBlock) -> list[Any]:
    """:func:`_column_arrays` of a :class:`~sensorimotor.store.columnrows.RowBlock`."""
    arrays: list[Any] = ["{" + ",".join(map(str, column)) + "}" for column in rows.ints.T.tolist()]
    if rows.payloads is not None and any(p is not None for p in rows.payloads):
        arrays.append(list(rows.payloads))
    else:
        arrays.append("{" + ",".join(["NULL"] * len(rows)) + "}")
    return arrays


@contextmanager
def _guard(where: str) -> Iterator[None]:
    """Turn "this is not a (sound) database" errors into a :class:`LogError`."""
    try:
        yield
    except IntegrityError:
        raise
    except DatabaseError as exc:
        cause = exc.orig if exc.orig is not None else exc
        error = _as_log_error(where, cause)
        if error is not cause:
            raise error from None
        raise


def _as_log_error(where: str, exc: BaseException) -> BaseException:
    """A :class:`LogError` for a corrupt database, else ``exc`` itself."""
    message = str(exc)
    lowered = message.lower()
    if "malformed" in lowered or "not a database" in lowered or "corrupt" in lowered:
        return LogError(f"{where}: the database is corrupt ({message})")
    return exc
