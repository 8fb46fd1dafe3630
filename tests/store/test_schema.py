"""Append-only as a property of the database; layout and event schema versions; files that
are not logs are refused and left untouched."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path
from typing import Any

import pytest

from sct_model import events as ev
from sct_model.events import ObsEvent, RewardEvent
from sensorimotor.store.errors import LogError
from sensorimotor.store.info import log_info
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.store.conftest import _plain
from tests.store.test_recorder_contract import episode, run_event
from tests.synthetic import walk_events


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def make_log(path: Path, steps: int = 50) -> None:
    with SqlLog.open(str(path)) as log:
        log.append(list(walk_events(steps, episode=20)))


# -- append-only ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sql",
    [
        "UPDATE sct_events SET x = x + 1 WHERE seq = 2",
        "DELETE FROM sct_events WHERE seq = 2",
        "DELETE FROM sct_events",
        "UPDATE sct_streams SET run = 'other'",
        "DELETE FROM sct_labels",
    ],
)
def test_sqlite_refuses_changes_through_raw_sql(tmp_path: Path, sql: str) -> None:
    path = tmp_path / "log.db"
    make_log(path)
    con = sqlite3.connect(path)
    try:
        before = con.execute("SELECT * FROM sct_events ORDER BY seq").fetchall()
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            con.execute(sql)
        con.rollback()
        assert con.execute("SELECT * FROM sct_events ORDER BY seq").fetchall() == before
    finally:
        con.close()


@pytest.mark.parametrize(
    "sql",
    [
        "UPDATE sct_events SET x = x + 1",
        "DELETE FROM sct_events",
        "TRUNCATE sct_events CASCADE",
        "UPDATE sct_streams SET run = 'other'",
    ],
)
def test_postgresql_refuses_changes_through_raw_sql(pg_url: str, sql: str) -> None:
    import psycopg

    with SqlLog.open(pg_url) as log:
        log.append([run_event(), *episode()])
        n = log.last_seq()
    schema = pg_url.rsplit("search_path%3D", 1)[1]
    with psycopg.connect(_plain(pg_url.split("?")[0]), autocommit=True) as conn:
        conn.execute(f'SET search_path TO "{schema}"')
        with pytest.raises(psycopg.Error, match="append-only"):
            conn.execute(sql)
        row = conn.execute("SELECT count(*), sum(x) FROM sct_events").fetchone()
    assert row is not None and row[0] == n


# -- layout version ---------------------------------------------------------------------
def test_newer_layout_is_refused(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append([run_event()])
        with log.write_tx() as conn:
            conn.exec_driver_sql("UPDATE sct_meta SET value = '99' WHERE key = 'layout_version'")
    with pytest.raises(LogError, match="layout version is 99, newer"):
        SqlLog.open(sql_db)


def test_missing_log_is_not_created_when_reading(tmp_path: Path) -> None:
    path = tmp_path / "absent.db"
    with pytest.raises(LogError, match="no event log"):
        SqlLog.open(str(path), create=False)
    assert not path.exists()


def test_missing_log_in_postgresql(pg_url: str) -> None:
    with pytest.raises(LogError, match="no sct event log"):
        SqlLog.open(pg_url, create=False)


# -- files that are not logs --------------------------------------------------------------
def foreign_sqlite(path: Path) -> None:
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, body TEXT)")
    con.execute("INSERT INTO notes (body) VALUES ('keep me')")
    con.commit()
    con.close()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_text("hello, I am a text file\n"), "not an SQLite database"),
        (lambda p: p.write_bytes(bytes(range(256)) * 40), "not an SQLite database"),
        (
            lambda p: p.write_bytes(b"SQLite format 3\x00" + b"\xff" * 5000),
            "corrupt or unreadable",
        ),
        (foreign_sqlite, "of something else"),
    ],
    ids=["text", "binary", "bad-sqlite", "foreign-sqlite"],
)
@pytest.mark.parametrize("create", [True, False])
def test_non_log_file_is_refused_and_unchanged(
    tmp_path: Path, make: Any, message: str, create: bool
) -> None:
    path = tmp_path / "given.db"
    make(path)
    before = digest(path)
    with pytest.raises(LogError, match=message):
        SqlLog.open(str(path), create=create)
    assert digest(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["given.db"]


def test_corrupt_log_gets_a_clear_error_and_is_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    make_log(path, steps=3000)
    data = bytearray(path.read_bytes())
    page = 4096
    for k in range(3 * page, len(data), 5 * page):  # scribble over b-tree pages
        data[k : k + 64] = b"\x7f" * 64
    path.write_bytes(bytes(data))
    before = digest(path)
    with pytest.raises(LogError, match="corrupt"), SqlLog.open(str(path), create=False) as log:
        log_info(log)
        list(log.read())
    assert digest(path) == before


# -- event schema versions --------------------------------------------------------------
def bump_schema_version(monkeypatch: pytest.MonkeyPatch, version: int, upcaster: Any) -> None:
    """Pretend this code is at ``version`` with ``upcaster`` from ``version - 1``
    (``upcast``'s default ``current`` is bound when sct_model.events is imported)."""
    monkeypatch.setattr(ev, "SCHEMA_VERSION", version)
    defaults = ev.upcast.__defaults__
    assert defaults is not None
    monkeypatch.setattr(ev.upcast, "__defaults__", (*defaults[:-1], version))
    monkeypatch.setitem(ev.UPCASTERS, version - 1, upcaster)


def test_older_event_versions_are_upcast_on_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "log.db"
    steps = list(walk_events(200, episode=50, label_obs=True, objects=("cup", "ball")))
    with SqlLog.open(str(path)) as log:
        log.append(steps)  # written as this version

    newer = ev.SCHEMA_VERSION + 1

    def rename_cup(data: dict[str, Any]) -> dict[str, Any]:
        if data.get("object") == "cup":
            data["object"] = "mug"  # the next version renamed the cup
        return data

    bump_schema_version(monkeypatch, newer, rename_cup)
    with SqlLog.open(str(path), create=False) as log:
        read = [s.event for s in log.read()]
        assert all(e.v == newer for e in read)
        objects = {e.object for e in read if isinstance(e, ObsEvent)}
        assert objects == {"mug", "ball"}
        result = replay(log, use_snapshots=False)
        labels = set(result.fold.summary()["agents"][0]["objects"])
        assert labels == {"mug", "ball"}


def test_newer_event_version_is_refused_not_misread(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append([run_event(), *episode(steps=2)])
        with log.write_tx() as conn:  # a row as a newer sct would write it
            conn.exec_driver_sql(
                "INSERT INTO sct_events (stream, ep, kind, v, t, x, label, dig, at, payload) "
                "SELECT stream, ep, kind, 3, t + 100, x, label, dig, at, payload "
                "FROM sct_events WHERE seq = 3"
            )
        with pytest.raises(LogError, match="schema version 3, newer"):
            list(log.read())
        with pytest.raises(LogError, match="schema version 3, newer"):
            replay(log, use_snapshots=False)


def test_event_versions_are_stored(tmp_path: Path) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append([run_event(), RewardEvent(run="r1", agent="a1", t=0, value=1)])
        with log.read_tx() as conn:
            versions = {int(r[0]) for r in conn.exec_driver_sql("SELECT v FROM sct_events")}
    assert versions == {ev.SCHEMA_VERSION}
