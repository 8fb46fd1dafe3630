"""The disk-full hint is given only when the disk is out of space (SQLite's SQLITE_FULL, an
OSError with ENOSPC), not for every disk I/O error."""

from __future__ import annotations

import errno
import sqlite3
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url

from sensorimotor.store.engine import explain_open_error


def _sqlite_full(path: Path) -> sqlite3.Error:
    """A real SQLITE_FULL: a database that may not grow past two pages."""
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE t (x BLOB)")
        conn.execute("PRAGMA max_page_count = 2")
        try:
            conn.execute("INSERT INTO t VALUES (?)", (b"x" * 100_000,))
        except sqlite3.Error as exc:
            return exc
    pytest.fail("SQLite wrote past max_page_count")


def test_a_full_disk_gets_the_hint(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    exc = _sqlite_full(path)
    message = str(explain_open_error(make_url(f"sqlite:///{path}"), exc))
    assert "full" in str(exc) and "the disk is full" in message, message


def test_enospc_behind_the_error_gets_the_hint(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as inner:
            raise sqlite3.OperationalError("disk I/O error") from inner
    except sqlite3.OperationalError as exc:
        message = str(explain_open_error(make_url(f"sqlite:///{path}"), exc))
    assert "the disk is full" in message, message


def test_another_disk_io_error_gets_no_disk_hint(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    exc = sqlite3.OperationalError("disk I/O error")
    message = str(explain_open_error(make_url(f"sqlite:///{path}"), exc))
    assert "disk I/O error" in message and "full" not in message, message


def test_a_server_out_of_space_gets_the_hint() -> None:
    url = make_url("postgresql+psycopg://u@127.0.0.1/test")
    exc = RuntimeError('could not extend file "base/1/2": No space left on device')
    assert "disk is full" in str(explain_open_error(url, exc))
    other = RuntimeError("could not read block 3 in file: read only 0 of 8192 bytes")
    assert "full" not in str(explain_open_error(url, other))
