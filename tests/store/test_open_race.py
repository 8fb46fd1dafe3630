"""Two writers opening a new SQLite log at once (issue 22): the read-only look of the one must
never delete the -wal and -shm files that the other is using (that was the "disk I/O error"
of ``test_two_writers_on_one_log[sqlite-file]`` under load)."""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.engine import URL

from sensorimotor.store import engine
from sensorimotor.store.engine import explain_open_error, probe_sqlite_file
from sensorimotor.store.log import SqlLog


def test_the_look_leaves_the_files_of_a_log_being_created(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "log.db"
    with contextlib.closing(sqlite3.connect(path)) as first:
        first.execute("PRAGMA journal_mode = WAL")  # a new file; its -wal, -shm go at close
    wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
    assert not wal.exists() and not shm.exists()
    real_connect = sqlite3.connect
    other: list[sqlite3.Connection] = []

    def connect(*args: Any, **kwargs: Any) -> sqlite3.Connection:
        # the other writer starts making its log between our look at the folder and ours
        creator = real_connect(path, isolation_level=None, check_same_thread=False)
        creator.execute("BEGIN IMMEDIATE")
        creator.execute("CREATE TABLE being_made (x)")
        other.append(creator)
        return real_connect(*args, **kwargs)

    monkeypatch.setattr(engine.sqlite3, "connect", connect)
    assert probe_sqlite_file(path, create=True) == "new"
    assert wal.exists() and shm.exists()  # in use by the other writer: left alone
    creator = other[0]
    creator.execute("INSERT INTO being_made VALUES (1)")
    creator.execute("COMMIT")
    creator.close()
    with contextlib.closing(real_connect(path)) as check:
        assert check.execute("SELECT x FROM being_made").fetchall() == [(1,)]


def test_many_writers_make_one_new_log(tmp_path: Path) -> None:
    for round_ in range(12):
        path = tmp_path / f"log{round_}.db"
        errors: list[BaseException] = []
        start = threading.Barrier(3)
        threads = [
            threading.Thread(target=_open_and_write, args=(path, f"w{i}", start, errors))
            for i in range(3)
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        assert errors == []
        with SqlLog.open(str(path), create=False) as log:
            assert log.last_seq() == 3 * 8


def _open_and_write(
    path: Path, run: str, start: threading.Barrier, errors: list[BaseException]
) -> None:
    from tests.store.test_recorder_contract import episode, run_event

    try:
        start.wait()
        with SqlLog.open(str(path)) as log:
            log.append([run_event(run, "a")])
            log.append(episode(run, "a", steps=2))
    except BaseException as exc:
        errors.append(exc)


def test_only_a_full_disk_is_called_one(tmp_path: Path) -> None:
    url = URL.create("sqlite", database=str(tmp_path / "x.db"))
    io = explain_open_error(url, sqlite3.OperationalError("disk I/O error"))
    assert "disk is full" not in str(io) and "disk I/O error" in str(io)
    full = explain_open_error(url, sqlite3.OperationalError("database or disk is full"))
    assert "(the disk is full: free some space)" in str(full)
