"""Errors that are the user's mistake: printed as one line, no traceback.

:func:`describe_failure` turns whatever a command raised into that line and an exit code.
Errors the code raises on purpose (``UsageError``, ``LogError``, the model's and the
protocol's errors: all ``ValueError`` subclasses with a message saying what is allowed) are
printed as they are (exit 2).  Anything else (a driver's ``DatabaseError``, a decoding error
deep in a read, ...) is most often a damaged log: where the command's log is a SQLite file,
SQLite's own ``quick_check`` decides, and a damaged log is named as such.  Otherwise the
failure is printed as one line with its type (exit 1); ``SCT_TRACEBACK=1`` prints the
traceback too, for a bug report.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import traceback


class UsageError(Exception):
    """A bad argument, file or setting, with a message saying what is allowed."""


def describe_failure(exc: BaseException, db: str | None = None) -> tuple[str, int]:
    """The one-line message and exit code for ``exc`` raised by a command whose log is
    ``db`` (a ``--db`` value, None where the command has none)."""
    if os.environ.get("SCT_TRACEBACK"):
        traceback.print_exception(exc)
    if isinstance(exc, UsageError) or _designed(exc):
        return str(exc), 2
    damage = _damage(db)
    if damage is not None:
        where, why = damage
        return (
            f"the log {where} is damaged (SQLite's check says: {why}); nothing was changed. "
            "Restore it from a copy, or export what is readable with `sct log export --upto SEQ`",
            2,
        )
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    what = f"{type(exc).__name__}: {first}"
    if db is not None and _is_file(db):
        return (
            f"reading the log {db} failed ({what}): a value in it may be damaged; "
            f"`sct log info --check --db {db}` checks it (SCT_TRACEBACK=1 shows where)",
            1,
        )
    return f"{what} (unexpected; SCT_TRACEBACK=1 shows where)", 1


def _designed(exc: BaseException) -> bool:
    """A ValueError subclass of this project (or a library's own error type with a message
    meant for users), not a builtin one raised by a failed conversion."""
    return isinstance(exc, ValueError) and type(exc).__module__ != "builtins"


def _is_file(db: str) -> bool:
    from sensorimotor.store.engine import resolve_url, sqlite_path

    try:
        path = sqlite_path(resolve_url(db))
    except ValueError:
        return False
    return path is not None and path.is_file()


def _damage(db: str | None) -> tuple[str, str] | None:
    """(path, SQLite's complaint) where ``db`` names a SQLite file that fails quick_check."""
    if db is None:
        return None
    from sensorimotor.store.engine import resolve_url, sqlite_path

    try:
        path = sqlite_path(resolve_url(db))
    except ValueError:
        return None
    if path is None or not path.is_file():
        return None
    try:
        uri = path.resolve().as_uri() + "?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as con:
            rows = con.execute("PRAGMA quick_check").fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:  # a schema SQLite cannot read
        return str(path), str(exc)
    found = [str(r[0]) for r in rows]
    return None if found == ["ok"] else (str(path), "; ".join(found[:3]))
