"""The shared ``--db`` option of every command that reads or writes a log."""

from __future__ import annotations

import argparse
import os
import sys

from sensorimotor.cli.errors import CheckUnfinished, UsageError, damage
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


CHECK_BUDGET_S = 3.0
"""How long a writer's start may spend on SQLite's check of the log's pages (about 300 MB of
log on a quiet machine); a larger log starts unchecked, with a warning."""


def refuse_damaged(db: str | None, budget_s: float | None = None) -> None:
    """Refuse a SQLite log with damaged pages before a writer (``sct serve``, ``sct demo``)
    writes into it: SQLite's quick_check, read-only, for at most ``budget_s`` (None:
    CHECK_BUDGET_S; a missing file is a new log; a server database is the server's to check)."""
    budget = CHECK_BUDGET_S if budget_s is None else budget_s
    try:
        found = damage(db or os.environ.get(ENV_DB) or DEFAULT_DB, budget_s=budget)
    except CheckUnfinished as unfinished:
        print(
            f"sct: the log {unfinished} is large: SQLite's check of its pages did not finish "
            f"in {budget:g} s and was left off (`sct log info --check` runs it in full)",
            file=sys.stderr,
        )
        return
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
