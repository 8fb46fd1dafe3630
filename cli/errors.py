"""Errors that are the user's mistake: printed as one line, no traceback.

:func:`describe_failure` turns whatever a command raised into that line and an exit code.
Errors the code raises on purpose (``UsageError``, ``LogError``, the model's and the
protocol's errors: all ``ValueError`` subclasses with a message saying what is allowed) are
printed as they are (exit 2).  Anything else (a driver's ``DatabaseError``, a decoding error
deep in a read, ...) is most often a damaged log: where the command's log is a SQLite file,
SQLite's own ``quick_check`` decides, and a damaged log is named as such.  Otherwise the
failure is printed as one line with its type (exit 1); ``SCT_TRACEBACK=1`` prints the
traceback too, for a bug report.  A file system error is named as what it is (a permission
error, a file that exists, a folder where a file was meant, a full disk), never as damage,
and so is a log that is read-only or locked.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
import time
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
    if isinstance(exc, OSError):
        return file_error(exc)
    named = _named_database_error(exc, db)
    if named is not None:
        return named, 2
    found = damage(db)
    if found is not None:
        where, why = found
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


PERMISSION = (errno.EACCES, errno.EPERM, errno.EROFS)


def file_error(exc: OSError) -> tuple[str, int]:
    """The line and exit code for a file system error: what it is, and about which file."""
    target = exc.filename if exc.filename is not None else "a file"
    why = exc.strerror or str(exc)
    if exc.errno in PERMISSION:
        return (
            f"permission denied: {target} ({why}); check the permissions of it and its folder",
            2,
        )
    if isinstance(exc, FileExistsError):
        return f"{target} exists ({why})", 2
    if isinstance(exc, IsADirectoryError):
        return f"{target} is a folder, not a file", 2
    if isinstance(exc, NotADirectoryError):
        return f"{target}: a part of the path is a file, not a folder", 2
    if isinstance(exc, FileNotFoundError):
        return f"{target}: no such file or folder", 2
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device while writing {target}", 1
    return f"{target}: {why}", 1


def _named_database_error(exc: BaseException, db: str | None) -> str | None:
    """A driver's error that says what is wrong with a log file (read-only, locked, not
    openable): the store's own words for it; None for any other error."""
    if db is None or not isinstance(getattr(exc, "orig", exc), sqlite3.Error):
        return None
    words = str(getattr(exc, "orig", exc)).lower()
    if not any(w in words for w in ("readonly", "read-only", "unable to open", "locked")):
        return None
    from sensorimotor.store.engine import explain_open_error, resolve_url

    try:
        return str(explain_open_error(resolve_url(db), exc))
    except ValueError:
        return None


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


class CheckUnfinished(Exception):
    """SQLite's check of a log did not finish within its time budget."""


def damage(db: str | None, budget_s: float | None = None) -> tuple[str, str] | None:
    """(path, SQLite's complaint) where ``db`` names a SQLite file that fails quick_check.
    ``budget_s``: give up after that long (:class:`CheckUnfinished`): quick_check reads
    the whole file, about 10 ms per MB."""
    if db is None:
        return None
    from sensorimotor.store.engine import readonly_uri, resolve_url, sqlite_path

    try:
        path = sqlite_path(resolve_url(db))
    except ValueError:
        return None
    if path is None or not path.is_file():
        return None
    deadline = None if budget_s is None else time.monotonic() + budget_s
    try:
        uri = readonly_uri(path)
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as con:
            if deadline is not None:
                con.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
            rows = con.execute("PRAGMA quick_check").fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:  # a schema SQLite cannot read
        if deadline is not None and time.monotonic() > deadline and "interrupt" in str(exc):
            raise CheckUnfinished(str(path)) from None
        return str(path), str(exc)
    found = [str(r[0]) for r in rows]
    return None if found == ["ok"] else (str(path), "; ".join(found[:3]))
