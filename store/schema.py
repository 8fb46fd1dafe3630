"""The log's tables (SQLAlchemy Core), its append-only triggers and its layout version.

``sct_events`` holds one row per event, ``seq`` being the fold order.  The columns a replay
needs are plain integers; the rest of an event is compact JSON in ``payload``:

    seq      integer primary key, monotonic: the fold order
    stream   sct_streams.id, one stream per (run, agent)
    ep       episode number within the stream (0 before its first obs t=0)
    kind     1 obs, 2 action, 3 reward, 4 run, 5 object, 6 phase, 7 end
    v        the event's schema version
    t        obs/action/reward/object/phase t (0 for run and end)
    x        obs s, action a, reward value (0 otherwise)
    label    sct_labels.id of obs object, action mode, object label (0: none)
    dig      64-bit digest of payload (0: no payload)
    at       wall-clock commit time, unix milliseconds (not part of the event)
    payload  the event's other fields as JSON, NULL when there are none

A unique index on (stream, ep, t, kind, x, label, dig) is the idempotency key; see
docs/store.md.  ``sct_meta`` holds ``layout_version``: a log written by a newer layout is
refused, not misread.  ``sct_segments`` lists the archive's segment files (layout 2: a log
with archived events, see :mod:`sensorimotor.store.archive`).
"""

from __future__ import annotations

from sqlalchemy import (
    BigInteger,
    Column,
    Connection,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    SmallInteger,
    String,
    Table,
    Text,
    UniqueConstraint,
    text,
)

from sct_model.events import STEP_KINDS, Kind
from sensorimotor.store.errors import LogError

LAYOUT_VERSION = 2
"""The newest table layout this code reads; a log with a newer one is refused."""
BASE_LAYOUT = 1
"""The layout a new log gets: every event in ``sct_events``."""
ARCHIVED_LAYOUT = 2
"""The layout of a log some of whose events are in segment files (``sct_segments``): an sct
that does not know the archive refuses it rather than read part of the log as all of it."""

KIND_CODES: dict[str, int] = {kind.label: int(kind) for kind in Kind}
"""The stored kind code of each event kind: :class:`sct_model.events.Kind`'s numbers."""
KIND_NAMES: dict[int, str] = {int(kind): kind.label for kind in Kind}
STEP_KINDS_MAX = int(max(STEP_KINDS))
"""Kinds with codes 1..3 (obs, action, reward) are step events, read as columns by replay."""

metadata = MetaData()

Seq = BigInteger().with_variant(Integer(), "sqlite")
"""INTEGER PRIMARY KEY on SQLite (the rowid), BIGINT identity elsewhere."""

meta = Table(
    "sct_meta",
    metadata,
    Column("key", String(64), primary_key=True),
    Column("value", Text, nullable=False),
)

streams = Table(
    "sct_streams",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run", String(200), nullable=False),
    Column("agent", String(200), nullable=False),
    UniqueConstraint("run", "agent", name="sct_streams_run_agent"),
)

labels = Table(
    "sct_labels",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("label", String(200), nullable=False, unique=True),
)

events = Table(
    "sct_events",
    metadata,
    Column("seq", Seq, primary_key=True, autoincrement=True),
    Column("stream", Integer, ForeignKey("sct_streams.id"), nullable=False),
    Column("ep", Integer, nullable=False),
    Column("kind", SmallInteger, nullable=False),
    Column("v", SmallInteger, nullable=False),
    Column("t", BigInteger, nullable=False),
    Column("x", BigInteger, nullable=False),
    Column("label", Integer, nullable=False),
    Column("dig", BigInteger, nullable=False),
    Column("at", BigInteger, nullable=False),
    Column("payload", Text, nullable=True),
)
Index(
    "sct_events_key",
    events.c.stream,
    events.c.ep,
    events.c.t,
    events.c.kind,
    events.c.x,
    events.c.label,
    events.c.dig,
    unique=True,
)
STREAM_INDEX = "sct_events_stream"
stream_index = Index(STREAM_INDEX, events.c.stream, events.c.seq)
"""A stream's position (its last seq) in one look: the write discipline's check."""
Index(
    "sct_events_structure",
    events.c.seq,
    sqlite_where=events.c.kind >= STEP_KINDS_MAX + 1,
    postgresql_where=events.c.kind >= STEP_KINDS_MAX + 1,
)

snapshots = Table(
    "sct_snapshots",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("seq", BigInteger, nullable=False),
    Column("tag", String(200), nullable=False),
    Column("scope", String(500), nullable=False),
    Column("created", Float, nullable=False),
    Column("blob", LargeBinary, nullable=False),
)
Index("sct_snapshots_find", snapshots.c.tag, snapshots.c.scope, snapshots.c.seq)

snapshot_positions = Table(
    "sct_snapshot_positions",
    metadata,
    Column("snapshot", Integer, primary_key=True, autoincrement=False),
    Column("positions", Text, nullable=False),
)
"""The position of each stream a snapshot covers (JSON); a snapshot without a row here was
written before snapshots recorded them (and is not used)."""

segments = Table(
    "sct_segments",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("first_seq", BigInteger, nullable=False),
    Column("last_seq", BigInteger, nullable=False, unique=True),
    Column("events", BigInteger, nullable=False),
    Column("file", String(500), nullable=False),
    Column("sha256", String(64), nullable=False),
    Column("bytes", BigInteger, nullable=False),
    Column("created", Float, nullable=False),
    Column("summary", Text, nullable=False),
)
"""One row per archive segment: the events with ``first_seq <= seq <= last_seq`` are in
``file`` (relative to the archive folder), ``events`` of them, its SHA-256 and size; ``summary``
(JSON) holds per stream and kind what ``sct log info`` shows (counts, seq, episode, t and
time spans)."""

PROTECTED = ("sct_events", "sct_streams", "sct_labels")
"""Tables whose rows are never updated or deleted (the database refuses it)."""

_SQLITE_TRIGGER = """
CREATE TRIGGER {table}_no_{op} BEFORE {OP} ON {table}
BEGIN
    SELECT RAISE(ABORT, 'sct event log is append-only: {OP} of {table} refused');
END
"""

_PG_FUNCTION = """
CREATE OR REPLACE FUNCTION sct_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    RAISE EXCEPTION USING
        MESSAGE = 'sct event log is append-only: ' || TG_OP || ' of ' || TG_TABLE_NAME
            || ' refused',
        ERRCODE = 'integrity_constraint_violation';
END
$$
"""

_PG_TRIGGERS = """
CREATE TRIGGER {table}_append_only BEFORE UPDATE OR DELETE ON {table}
    FOR EACH ROW EXECUTE FUNCTION sct_append_only();
CREATE TRIGGER {table}_no_truncate BEFORE TRUNCATE ON {table}
    FOR EACH STATEMENT EXECUTE FUNCTION sct_append_only()
"""


def has_log(conn: Connection) -> bool:
    """Whether the database (schema) of ``conn`` holds an sct log."""
    from sqlalchemy import inspect

    return bool(inspect(conn).has_table(meta.name))


def create_log(conn: Connection) -> None:
    """Create the tables, triggers and meta rows, inside the caller's transaction."""
    metadata.create_all(conn)
    dialect = conn.dialect.name
    if dialect == "sqlite":
        for table in PROTECTED:
            for op in ("update", "delete"):
                conn.exec_driver_sql(_SQLITE_TRIGGER.format(table=table, op=op, OP=op.upper()))
    elif dialect == "postgresql":
        conn.exec_driver_sql(_PG_FUNCTION)
        for table in PROTECTED:
            for statement in _PG_TRIGGERS.format(table=table).split(";"):
                conn.exec_driver_sql(statement)
    conn.execute(
        meta.insert(),
        [
            {"key": "layout_version", "value": str(BASE_LAYOUT)},
            {"key": "created_by", "value": "sct"},
        ],
    )


def has_stream_index(conn: Connection) -> bool:
    """Whether the log has :data:`STREAM_INDEX` (logs made before it lack it)."""
    from sqlalchemy import inspect

    return any(ix["name"] == STREAM_INDEX for ix in inspect(conn).get_indexes(events.name))


def create_stream_index(conn: Connection) -> None:
    """Add :data:`STREAM_INDEX` to a log made without it (inside the caller's transaction)."""
    stream_index.create(conn, checkfirst=True)


def check_layout(conn: Connection, where: str) -> int:
    """The log's layout version; :class:`LogError` when missing or newer than this code."""
    row = conn.execute(text("SELECT value FROM sct_meta WHERE key = 'layout_version'")).first()
    if row is None:
        raise LogError(f"{where}: sct_meta has no layout_version; not an sct event log")
    try:
        version = int(row[0])
    except ValueError:
        raise LogError(f"{where}: layout_version is {row[0]!r}, not a number") from None
    if version > LAYOUT_VERSION:
        raise LogError(
            f"{where}: the log's layout version is {version}, newer than this sct "
            f"understands ({LAYOUT_VERSION}); upgrade sct to read it"
        )
    return version


_SQLITE_ARCHIVED_DELETE = """
CREATE TRIGGER sct_events_no_delete BEFORE DELETE ON sct_events
WHEN OLD.seq > (SELECT coalesce(max(last_seq), 0) FROM sct_segments)
BEGIN
    SELECT RAISE(ABORT, 'sct event log is append-only: DELETE of sct_events refused');
END
"""

_PG_ARCHIVED_FUNCTION = """
CREATE OR REPLACE FUNCTION sct_archived_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF OLD.seq <= (SELECT coalesce(max(last_seq), 0) FROM sct_segments) THEN
        RETURN OLD;
    END IF;
    RAISE EXCEPTION USING
        MESSAGE = 'sct event log is append-only: DELETE of sct_events refused',
        ERRCODE = 'integrity_constraint_violation';
END
$$
"""

_PG_ARCHIVED_TRIGGERS = (
    "DROP TRIGGER IF EXISTS sct_events_append_only ON sct_events",
    "DROP TRIGGER IF EXISTS sct_events_no_update ON sct_events",
    "DROP TRIGGER IF EXISTS sct_events_no_delete ON sct_events",
    "CREATE TRIGGER sct_events_no_update BEFORE UPDATE ON sct_events "
    "FOR EACH ROW EXECUTE FUNCTION sct_append_only()",
    "CREATE TRIGGER sct_events_no_delete BEFORE DELETE ON sct_events "
    "FOR EACH ROW EXECUTE FUNCTION sct_archived_only()",
)


def layout_of(conn: Connection) -> int:
    """The layout version the log records (its ``sct_meta`` row)."""
    row = conn.execute(text("SELECT value FROM sct_meta WHERE key = 'layout_version'")).first()
    return int(row[0]) if row is not None else BASE_LAYOUT


def enable_archive(conn: Connection) -> None:
    """Migrate a log to :data:`ARCHIVED_LAYOUT` (inside the caller's write transaction; once):
    the segments table, and a delete trigger that lets only rows a committed segment covers
    go.  Updates, truncation and every other delete stay refused by the database."""
    if layout_of(conn) >= ARCHIVED_LAYOUT:
        return
    segments.create(conn, checkfirst=True)
    if conn.dialect.name == "sqlite":
        conn.exec_driver_sql("DROP TRIGGER IF EXISTS sct_events_no_delete")
        conn.exec_driver_sql(_SQLITE_ARCHIVED_DELETE)
    elif conn.dialect.name == "postgresql":
        conn.exec_driver_sql(_PG_FUNCTION)
        conn.exec_driver_sql(_PG_ARCHIVED_FUNCTION)
        for statement in _PG_ARCHIVED_TRIGGERS:
            conn.exec_driver_sql(statement)
    conn.execute(
        text("UPDATE sct_meta SET value = :v WHERE key = 'layout_version'"),
        {"v": str(ARCHIVED_LAYOUT)},
    )
