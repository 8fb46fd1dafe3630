"""Where a log lives: ``--db`` values to SQLAlchemy URLs, engines with the right settings.

A ``--db`` value is a SQLite file path (``runs/a.db``) or any SQLAlchemy URL
(``sqlite:///a.db``, ``postgresql+psycopg://user@host/db``); left out, it is ``$SCT_DB`` or
``sct.db`` in the working folder.

SQLite settings (per connection): ``journal_mode=WAL`` (readers never block the writer),
``synchronous`` NORMAL by default (a process crash loses nothing committed; a power loss may
roll back the last few transactions) or FULL (every acknowledged transaction survives a power
loss, at a cost per commit), ``busy_timeout`` 10 s.  Transactions are explicit: a read
transaction is ``BEGIN`` (one consistent snapshot), a write transaction ``BEGIN IMMEDIATE``
(takes the write lock up front, so two writers never deadlock on a lock upgrade).

A read-only command opens a SQLite file read-only (:func:`readonly_uri`): ``mode=ro``, and
where no writer has the file open (no ``-wal`` beside it) also ``immutable=1``, so that
reading makes no ``-wal`` and ``-shm`` files beside the log and a log in a read-only folder
reads as any other.
"""

from __future__ import annotations

import errno
import os
import sqlite3
import time
from pathlib import Path
from typing import Any, Literal

from sqlalchemy import create_engine, event
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.pool import StaticPool

from sensorimotor.store.errors import LogError
from sensorimotor.store.names import DEFAULT_DB as DEFAULT_DB
from sensorimotor.store.names import ENV_DB as ENV_DB

SQLITE_HEADER = b"SQLite format 3\x00"
SUPPORTED_DIALECTS = ("sqlite", "postgresql")

Synchronous = Literal["NORMAL", "FULL"]
WRITE_FLAG = "sct_write"
"""Key in ``Connection.info``: while true, a transaction begun on the connection is a write one."""


def resolve_url(db: str | None = None) -> URL:
    """The SQLAlchemy URL for a ``--db`` value (None: ``$SCT_DB`` or ``sct.db``)."""
    value = db if db else os.environ.get(ENV_DB) or DEFAULT_DB
    if "://" not in value:
        return URL.create("sqlite", database=str(Path(value).expanduser()))
    try:
        url = make_url(value)
    except ArgumentError as exc:
        raise LogError(f"--db {value!r} is not a file path or SQLAlchemy URL: {exc}") from None
    if url.get_backend_name() not in SUPPORTED_DIALECTS:
        raise LogError(
            f"--db {value!r}: database {url.get_backend_name()!r} is not supported; "
            f"use a SQLite file or one of {', '.join(SUPPORTED_DIALECTS)} URLs"
        )
    return url


def display_url(url: URL) -> str:
    """The URL as shown to a user: a SQLite file as its path, passwords hidden."""
    if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:":
        return url.database
    return url.render_as_string(hide_password=True)


def sqlite_path(url: URL) -> Path | None:
    """The file of a SQLite URL, None for in-memory SQLite and other databases."""
    if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
        return None
    if url.database.startswith("file:"):
        return None  # a URI filename: leave its handling to SQLite
    return Path(url.database)


def probe_sqlite_file(path: Path, create: bool) -> Literal["new", "log"]:
    """Look at a SQLite file without changing it: "new" (absent or empty: a log may be made
    there), "log" (an sct log).  Raises :class:`LogError` for anything else."""
    if not path.exists():
        if not create:
            raise LogError(f"no event log at {path} (the file does not exist)")
        folder = path.parent
        if not folder.is_dir():
            raise LogError(f"cannot make a log at {path}: the folder {folder} does not exist")
        return "new"
    if not path.is_file():
        raise LogError(f"{path} is not a file, so not an event log")
    if path.stat().st_size == 0:
        if not create:
            raise LogError(f"{path} is an empty file, not an event log")
        return "new"
    try:
        with path.open("rb") as fh:
            header = fh.read(len(SQLITE_HEADER))
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    if header != SQLITE_HEADER:
        raise LogError(f"{path} is not an SQLite database (so not an sct event log); not touched")
    sidecars = [Path(f"{path}-wal"), Path(f"{path}-shm")]
    existed = [p.exists() for p in sidecars]
    try:
        con = sqlite3.connect(readonly_uri(path), uri=True)
        try:
            names = {
                row[0] for row in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
            }
            if "sct_meta" in names:
                con.execute("SELECT key, value FROM sct_meta").fetchall()
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        if "unable to open" in str(exc):
            raise LogError(cannot_open(path, str(exc))) from None
        raise LogError(
            f"{path} is a corrupt or unreadable SQLite file ({exc}); not touched"
        ) from None
    if "sct_meta" in names:
        return "log"
    if not names:  # perhaps a log that another writer is creating right now: its -wal and
        if not create:  # -shm files are in use, so they stay (deleting them is its I/O error)
            raise LogError(f"{path} is an empty SQLite database, not an sct event log")
        return "new"
    for sidecar, was_there in zip(sidecars, existed, strict=True):
        if not was_there and sidecar.exists() and sidecar.stat().st_size == 0:
            sidecar.unlink()  # left by our read-only look at another program's database
    shown = ", ".join(sorted(names)[:5])
    raise LogError(
        f"{path} is an SQLite database of something else (tables: {shown}), not an sct "
        "event log; refusing to touch it"
    )


def cannot_open(path: Path, why: str) -> str:
    """The message for a SQLite file that cannot be opened: what SQLite needs."""
    return (
        f"cannot open the log {path} ({why}): the file must be readable and its folder "
        f"{path.parent} writable (SQLite keeps {path.name}-wal and {path.name}-shm beside it)"
    )


def explain_open_error(url: URL, exc: BaseException) -> LogError:
    """A :class:`LogError` for a database that could not be reached or opened: the driver's
    own words (first line) and, where they are clear, what to check."""
    cause = getattr(exc, "orig", None) or exc
    message = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
    where = display_url(url)
    path = sqlite_path(url)
    if path is not None:
        if "readonly" in message or "read-only" in message:
            return LogError(
                f"the log {path} is read-only ({message}); the service needs to write it"
            )
        if "unable to open" in message:
            return LogError(cannot_open(path, message))
        if "locked" in message:
            return LogError(
                f"the log {path} is locked ({message}): another program holds its write lock "
                "for more than 10 s (another `sct serve` on the same file?)"
            )
        if _disk_full(cause) or "database or disk is full" in message:  # SQLITE_FULL's words
            return LogError(f"the log {path}: {message} (the disk is full: free some space)")
        if "disk I/O" in message:  # SQLITE_IOERR: a read or write the file system failed
            code = getattr(cause, "sqlite_errorname", "SQLITE_IOERR")
            return LogError(
                f"the log {path}: {message} ({code}: the file system refused a read "
                "or write; check the disk and the file's permissions)"
            )
        return LogError(f"the log {path}: {message}")
    hint = ""
    lowered = message.lower()
    if "password authentication failed" in lowered or "no password supplied" in lowered:
        hint = "; check the user name and password in the URL"
    elif "role" in lowered and "does not exist" in lowered:
        hint = "; the user named in the URL is not a user of that server"
    elif "database" in lowered and "does not exist" in lowered:
        hint = "; create it first (createdb NAME) or name an existing database in the URL"
    elif "connection refused" in lowered or "resolve host" in lowered or "timeout" in lowered:
        hint = "; check the host and port in the URL and that the server is running"
    elif "permission denied" in lowered:
        hint = "; the user needs rights to create and write the sct_* tables"
    elif _disk_full(cause):
        hint = "; the server's disk is full"
    return LogError(f"cannot use the log {where}: {message}{hint}")


def readonly_uri(path: Path, follow: bool = False) -> str:
    """The SQLite URI that reads ``path`` and writes nothing beside it: ``mode=ro``, and where
    no writer has the file open (no ``-wal`` beside it: a writer in WAL mode keeps one while
    it is open) ``immutable=1`` too, for SQLite would otherwise make ``-wal`` and ``-shm``
    files there (and cannot, in a read-only folder).  ``follow``: a reader that waits for a
    writer's new rows (``sct tail --db``) is immutable only where no writer can come (a
    read-only folder: SQLite's writer needs to make its ``-wal`` there)."""
    uri = path.resolve().as_uri() + "?mode=ro"
    writer_may_come = follow and os.access(path.parent, os.W_OK)  # a writer needs the folder
    if not writer_may_come and not Path(f"{path}-wal").exists():
        uri += "&immutable=1"
    return uri


SQLITE_FULL = 13
"""SQLite's primary result code for a write that found no space (its ``ENOSPC``)."""


def _disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or what caused it) says the disk is out of space: SQLite's
    SQLITE_FULL, an ``OSError`` with ``ENOSPC``, or a server's "No space left on device".
    Any other I/O error (a short read, a lock that failed) is not blamed on the disk."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        code = getattr(current, "sqlite_errorcode", None)
        if isinstance(code, int) and code & 0xFF == SQLITE_FULL:
            return True
        if isinstance(current, OSError) and current.errno == errno.ENOSPC:
            return True
        if "no space left on device" in str(current).lower():
            return True
        current = getattr(current, "orig", None) or current.__cause__ or current.__context__
    return False


def make_engine(
    url: URL,
    synchronous: Synchronous = "NORMAL",
    *,
    readonly: str | None = None,
) -> Engine:
    """An engine for ``url`` with the log's connection settings (see the module doc);
    ``readonly``: the :func:`readonly_uri` of a SQLite file to read instead (every connection
    is read-only)."""
    sync = str(synchronous).upper()
    if sync not in ("NORMAL", "FULL"):
        raise LogError(f"synchronous is {synchronous!r}; allowed: NORMAL, FULL")
    backend = url.get_backend_name()
    if backend == "sqlite" and readonly is not None:
        uri = readonly

        def connect() -> sqlite3.Connection:
            return sqlite3.connect(uri, uri=True, check_same_thread=False)

        engine = create_engine(url, creator=connect)
        _sqlite_settings(engine, None)
        return engine
    if backend == "sqlite":
        kwargs: dict[str, Any] = {}
        if url.database in (None, "", ":memory:"):  # one in-memory database per engine
            kwargs = {"poolclass": StaticPool, "connect_args": {"check_same_thread": False}}
        engine = create_engine(url, **kwargs)
        _sqlite_settings(engine, sync)
        return engine
    if backend == "postgresql":
        return create_engine(url, pool_pre_ping=False)
    raise LogError(f"database {backend!r} is not supported; use {', '.join(SUPPORTED_DIALECTS)}")


def _set_wal(cur: Any, tries: int = 200) -> None:
    """Switch a file to WAL. The switch needs the file to itself and SQLite does not wait for
    it (busy_timeout does not apply), so two writers opening a new log at once retry."""
    for attempt in range(tries):
        try:
            cur.execute("PRAGMA journal_mode = WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or attempt == tries - 1:
                raise
            time.sleep(0.01)


def _sqlite_settings(engine: Engine, synchronous: str | None) -> None:
    """The connection settings; ``synchronous`` None: a read-only connection (it leaves the
    journal mode as the file has it)."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # transactions are ours, see _on_begin
        cur = dbapi_connection.cursor()
        try:
            cur.execute("PRAGMA busy_timeout = 10000")
            if synchronous is not None:
                _set_wal(cur)
                cur.execute(f"PRAGMA synchronous = {synchronous}")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.info.get(WRITE_FLAG) else "BEGIN")
