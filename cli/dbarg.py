"""The shared ``--db`` option of every command that reads or writes a log."""

from __future__ import annotations

import argparse
import os

from sensorimotor.cli.errors import UsageError, damage
from sensorimotor.store.names import DEFAULT_DB, ENV_DB


def add_db_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--db PATH|URL`` (default ``$SCT_DB`` or ``sct.db``)."""
    parser.add_argument(
        "--db",
        metavar="PATH|URL",
        default=None,
        help=(
            "the event log: a SQLite file path or any SQLAlchemy URL, e.g. "
            "postgresql+psycopg://user@host/db "
            f"(default: ${ENV_DB} or {DEFAULT_DB} in the working folder)"
        ),
    )


def db_value(args: argparse.Namespace) -> str:
    """The ``--db`` value given, else ``$SCT_DB``, else ``sct.db``."""
    value = getattr(args, "db", None)
    return str(value or os.environ.get(ENV_DB) or DEFAULT_DB)


def refuse_damaged(db: str | None) -> None:
    """Refuse a SQLite log with damaged pages before a writer (``sct serve``, ``sct demo``)
    writes into it: SQLite's quick_check, read-only (a missing file is a new log; a server
    database is the server's to check)."""
    found = damage(db or os.environ.get(ENV_DB) or DEFAULT_DB)
    if found is not None:
        where, why = found
        raise UsageError(
            f"the log {where} is damaged (SQLite's check says: {why}); nothing was written. "
            "Restore it from a copy, or export what is readable with `sct log export --upto "
            "SEQ` and import that into a new log"
        )


def ready_to_write(db: str | None) -> None:
    """Refuse a log a writer cannot use before it starts: damaged pages (as
    :func:`refuse_damaged`), or a file, folder or database user that may not write (the
    store's own words: read-only, locked, ...).  A missing log is made here."""
    from sensorimotor.store.log import SqlLog

    refuse_damaged(db)
    with SqlLog.open(db) as log:
        log.check_writable()
