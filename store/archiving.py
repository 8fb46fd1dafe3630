"""Move sealed events out of the database into archive segments (``sct log archive``, the
retention of ``sct serve``).

What may go: every event at or before a boundary seq, where the boundary is the one asked
for (``before`` a seq, older than ``keep_days``, all but the latest ``keep_events``), held
back so that it never takes

* the last event of a run that goes on (the latest run of its agent without an ``end``): a
  writer's position, episode count and idempotency key of that run are read from its live
  rows, so its tail stays in the database (everything before it may go);
* the log's last event: SQLite numbers a new row after the highest one left.

A run that has ended, or that a later run of its agent replaced, is sealed and may go whole.

How: a snapshot of the default fold at the boundary first (folding starts there, not at the
log's beginning; the default fold's snapshots at or before the boundary are deleted just
before it is written, so that it takes their room), then segment after segment of at most
:data:`SEGMENT_EVENTS` events: the rows are read, written to the segment file (fsynced,
renamed into place, the folder fsynced), and then one write transaction records the segment
and deletes its rows (the database's delete trigger lets only rows that a committed segment
covers go).  A crash before that commit leaves every event in the database and a file no row
names, which the next archive removes; a crash after it leaves the events in the segment
only.  Never both, never neither.

The caller holds the log's write ownership: ``sct log archive`` takes the one-service lock of
a SQLite file (refused while ``sct serve`` holds it) and refuses agents a PostgreSQL shard
owns; ``sct serve --retain-days`` archives from a thread of its own.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import Connection, insert, text

from sensorimotor.store import schema
from sensorimotor.store.archive import (
    ARCHIVE_DIR_KEY,
    COLUMNS,
    Rows,
    archive_folder,
    archived_through,
    segments,
    write_segment,
)
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import now_ms
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import drop_snapshots, prune_snapshots, save_snapshot, scope_of

log_ = logging.getLogger("sct.store")

SEGMENT_EVENTS = 500_000
"""Most events per segment (one write transaction each; what a reader decodes at once)."""
DAY_MS = 86_400_000


@dataclass(frozen=True)
class Retention:
    """What stays live: events newer than ``keep_days`` days, or the latest ``keep_events``
    events, or those with seq >= ``before``; exactly one is set."""

    before: int | None = None
    keep_days: float | None = None
    keep_events: int | None = None

    def __post_init__(self) -> None:
        given = [v for v in (self.before, self.keep_days, self.keep_events) if v is not None]
        if len(given) != 1:
            raise LogError("archive: give exactly one of --before, --keep-days, --keep-events")
        if self.before is not None and self.before < 1:
            raise LogError(f"--before {self.before}; allowed: a seq >= 1")
        if self.keep_days is not None and not self.keep_days >= 0:
            raise LogError(f"--keep-days {self.keep_days}; allowed: a number >= 0")
        if self.keep_events is not None and self.keep_events < 0:
            raise LogError(f"--keep-events {self.keep_events}; allowed: an integer >= 0")


@dataclass(frozen=True)
class ArchiveReport:
    """What an archive did."""

    boundary: int
    """Every event with seq <= boundary is archived now."""
    moved: int
    """Events moved by this call."""
    segments: list[str]
    """The files written by this call."""
    snapshot_seq: int | None
    folder: str
    live_events: int


def cutoff(conn: Connection, keep: Retention, now: int | None = None) -> int:
    """The boundary ``keep`` asks for, before it is held back (module docstring)."""
    if keep.before is not None:
        return keep.before - 1
    if keep.keep_events is not None:
        row = conn.execute(
            text("SELECT seq FROM sct_events ORDER BY seq DESC LIMIT 1 OFFSET :n"),
            {"n": int(keep.keep_events)},
        ).first()
        return 0 if row is None else int(row[0])
    assert keep.keep_days is not None
    older = (now_ms() if now is None else now) - int(keep.keep_days * DAY_MS)
    return _last_before(conn, older)


def _last_before(conn: Connection, at_ms: int) -> int:
    """The seq of the last event committed before ``at_ms`` (commit times rise with seq:
    found by bisection on the seq, a few index looks)."""
    first = conn.exec_driver_sql("SELECT min(seq), max(seq) FROM sct_events").first()
    if first is None or first[0] is None:
        return 0
    lo, hi = int(first[0]), int(first[1])
    at_of = text("SELECT seq, at FROM sct_events WHERE seq >= :s ORDER BY seq LIMIT 1")
    found = 0
    while lo <= hi:
        mid = (lo + hi) // 2
        row = conn.execute(at_of, {"s": mid}).first()
        if row is None:
            hi = mid - 1
            continue
        seq, at = int(row[0]), int(row[1])
        if at < at_ms:
            found = max(found, seq)
            lo = seq + 1
        else:
            hi = mid - 1
    return found


def held_back(conn: Connection, boundary: int) -> int:
    """``boundary`` held back before the tail of every run that goes on and the log's last
    event (module docstring)."""
    last = int(conn.exec_driver_sql("SELECT max(seq) FROM sct_events").scalar() or 0)
    limit = min(boundary, last - 1)
    rows = conn.exec_driver_sql(
        "SELECT s.id, s.agent, (SELECT max(e.seq) FROM sct_events e WHERE e.stream = s.id) "
        "FROM sct_streams s ORDER BY s.id"
    ).all()
    latest: dict[str, tuple[int, int | None]] = {}
    for sid, agent, head in rows:  # in the order they started: the latest of each agent wins
        latest[str(agent)] = (int(sid), None if head is None else int(head))
    end = schema.KIND_CODES["end"]
    for _sid, head in latest.values():
        if head is None:
            continue
        kind = conn.execute(text("SELECT kind FROM sct_events WHERE seq = :s"), {"s": head})
        if int(kind.scalar_one()) != end:
            limit = min(limit, head - 1)
    return max(limit, 0)


def _rows(conn: Connection, lo: int, hi: int, limit: int) -> Rows:
    """The stored rows ``lo < seq <= hi``, at most ``limit`` of them, as columns."""
    found = conn.execute(
        text(
            f"SELECT {', '.join(COLUMNS)}, payload FROM sct_events "
            "WHERE seq > :lo AND seq <= :hi ORDER BY seq LIMIT :n"
        ),
        {"lo": lo, "hi": hi, "n": limit},
    ).all()
    if not found:
        return Rows({name: np.zeros(0, np.int64) for name in COLUMNS}, [])
    table = np.array([row[:-1] for row in found], dtype=np.int64)
    columns = {name: np.ascontiguousarray(table[:, i]) for i, name in enumerate(COLUMNS)}
    return Rows(columns, [row[-1] for row in found])


def _summary(rows: Rows) -> list[list[int]]:
    """Per (stream, kind) of ``rows``: what :class:`~sensorimotor.store.archive.Segment`'s
    summary holds."""
    out: list[list[int]] = []
    key = rows["stream"] * 16 + rows["kind"]
    for k in np.unique(key).tolist():
        pick = key == k
        seq, ep, t, at = rows["seq"][pick], rows["ep"][pick], rows["t"][pick], rows["at"][pick]
        out.append(
            [
                k // 16,
                k % 16,
                int(pick.sum()),
                int(seq.min()),
                int(seq.max()),
                int(ep.max()),
                int(t.min()),
                int(t.max()),
                int(at.min()),
                int(at.max()),
            ]
        )
    return out


def _folder(log: SqlLog, conn: Connection, folder: str | Path | None) -> Path:
    """The archive folder: beside a SQLite file; for PostgreSQL the one it records, or
    ``folder`` (then recorded)."""
    known = archive_folder(log, conn)
    if known is not None and log.dialect == "sqlite":
        if folder is not None and Path(folder).resolve() != known.resolve():
            raise LogError(
                f"--archive-dir {folder}: a SQLite log keeps its archive beside it, in {known}"
            )
        return known
    if known is not None:
        if folder is not None and Path(folder).resolve() != known.resolve():
            raise LogError(
                f"--archive-dir {folder}: the log's archive is in {known} (the log records it)"
            )
        return known
    if folder is None:
        raise LogError(
            f"{log.where}: a PostgreSQL log has no file to keep its archive beside; "
            "name a folder with --archive-dir (recorded in the log at the first archive)"
        )
    chosen = Path(folder).resolve()
    conn.execute(
        insert(schema.meta).values(key=ARCHIVE_DIR_KEY, value=str(chosen)),
    )
    return chosen


def _segment_name(lo: int, hi: int) -> str:
    return f"seg-{lo:012d}-{hi:012d}.mcap"


def _remove_orphans(folder: Path, known: set[str]) -> None:
    """Files a crashed archive left: segments no row names, and temporary files."""
    for path in [*folder.glob("seg-*.mcap"), *folder.glob("seg-*.mcap.tmp")]:
        if path.name not in known:
            log_.warning("archive %s: removing %s, which no segment row names", folder, path.name)
            path.unlink(missing_ok=True)


def archive(
    log: SqlLog,
    keep: Retention,
    *,
    folder: str | Path | None = None,
    now: int | None = None,
    snapshot: bool = True,
    before_commit: Callable[[Path], None] | None = None,
) -> ArchiveReport:
    """Archive the sealed events ``keep`` lets go (module docstring); the caller holds the
    log's write ownership.  ``before_commit``: called with each segment file after it is
    written and before its transaction commits (a test's crash)."""
    with _one_archive(log):
        return _archive(log, keep, folder, now, snapshot, before_commit)


ARCHIVE_LOCK = 727467
"""PostgreSQL advisory lock key held while one archives (one archive at a time)."""


@contextlib.contextmanager
def _one_archive(log: SqlLog) -> Iterator[None]:
    """On PostgreSQL, the advisory lock that lets one archive run at a time (on SQLite the
    caller holds the file's lock)."""
    if log.dialect != "postgresql":
        yield
        return
    with log.read_tx() as conn:
        conn.exec_driver_sql(f"SELECT pg_advisory_lock({ARCHIVE_LOCK})")
    try:
        yield
    finally:
        with log.read_tx() as conn:
            conn.exec_driver_sql(f"SELECT pg_advisory_unlock({ARCHIVE_LOCK})")


def _archive(
    log: SqlLog,
    keep: Retention,
    folder: str | Path | None,
    now: int | None,
    snapshot: bool,
    before_commit: Callable[[Path], None] | None,
) -> ArchiveReport:
    with log.write_tx() as conn:
        schema.enable_archive(conn)
        where = _folder(log, conn, folder)
    where.mkdir(parents=True, exist_ok=True)
    with log.read_tx() as conn:
        through = archived_through(conn)
        boundary = held_back(conn, cutoff(conn, keep, now))
        known = {s.file for s in segments(conn)}
        names = log.stream_names(conn)
        labels = log.label_names(conn)
    _remove_orphans(where, known)
    written: list[str] = []
    moved = 0
    snapshot_seq = None
    if boundary > through:
        if snapshot:
            result = replay(log, upto=boundary, progress=False)
            drop_snapshots(log, result.fold.version_tag, scope_of(), boundary)
            save_snapshot(log, result.fold, boundary)
            snapshot_seq = boundary
        lo = through
        while lo < boundary:
            with log.read_tx() as conn:
                rows = _rows(conn, lo, boundary, SEGMENT_EVENTS)
            if not len(rows):
                break
            full = len(rows) == SEGMENT_EVENTS
            hi = int(rows["seq"][-1]) if full else boundary
            name = _segment_name(lo + 1, hi)
            path = where / name
            sha, size = write_segment(path, rows, names, labels)
            try:
                if before_commit is not None:
                    before_commit(path)
                with log.write_tx() as conn:
                    if archived_through(conn) != lo:
                        raise LogError(
                            f"{log.where}: another archive moved events meanwhile; "
                            "one archive at a time"
                        )
                    conn.execute(
                        insert(schema.segments).values(
                            first_seq=lo + 1,
                            last_seq=hi,
                            events=len(rows),
                            file=name,
                            sha256=sha,
                            bytes=size,
                            created=time.time(),
                            summary=json.dumps(_summary(rows), separators=(",", ":")),
                        )
                    )
                    gone = conn.execute(
                        text("DELETE FROM sct_events WHERE seq > :lo AND seq <= :hi"),
                        {"lo": lo, "hi": hi},
                    ).rowcount
                    if gone != len(rows):
                        raise LogError(
                            f"{log.where}: {gone} rows of seq {lo + 1}..{hi} deleted, "
                            f"{len(rows)} archived; nothing moved"
                        )
            except BaseException:
                path.unlink(missing_ok=True)
                raise
            written.append(name)
            moved += len(rows)
            lo = hi
    if written:
        prune_snapshots(log, keep=2)  # the boundary's snapshot stays, older ones go
        _checkpoint(log)
    with log.read_tx() as conn:
        live = int(conn.exec_driver_sql("SELECT count(*) FROM sct_events").scalar() or 0)
        final = archived_through(conn)
    return ArchiveReport(final, moved, written, snapshot_seq, str(where), live)


def _checkpoint(log: SqlLog) -> None:
    """SQLite: copy the write-ahead log into the file and truncate it (the deletes made it
    grow by the pages they freed); where a reader keeps it busy, it stays for later."""
    if log.dialect != "sqlite" or log.readonly_uri is not None:
        return
    dbapi = log.conn.connection.driver_connection  # outside any transaction: autocommit
    dbapi.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()  # type: ignore[union-attr]
