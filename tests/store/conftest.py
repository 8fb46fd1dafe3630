"""Backends for the store's tests: in-memory, SQLite file, SQLite in memory, PostgreSQL.

PostgreSQL tests run when a server answers at ``$SCT_TEST_PG`` (default
``postgresql+psycopg://postgres@127.0.0.1:5432/test``), each in its own schema (through the
connection's ``search_path``), dropped afterwards; otherwise they skip, saying why.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import pytest

from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder, Recorder

PG_URL = os.environ.get("SCT_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
_pg_state: dict[str, str | None] = {}


def pg_unavailable() -> str | None:
    """Why PostgreSQL tests cannot run, or None when a server answers."""
    if "why" in _pg_state:
        return _pg_state["why"]
    why: str | None = None
    try:
        import psycopg
    except ImportError:
        why = "psycopg is not installed"
    else:
        try:
            psycopg.connect(_plain(PG_URL), connect_timeout=10).close()
        except Exception as exc:
            why = f"no PostgreSQL server answers at {PG_URL}: {str(exc).strip()[:120]}"
    _pg_state["why"] = why
    return why


def _plain(url: str) -> str:
    return url.replace("postgresql+psycopg://", "postgresql://", 1)


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A SQLAlchemy URL whose connections live in a fresh schema (dropped afterwards)."""
    why = pg_unavailable()
    if why:
        pytest.skip(why)
    import psycopg

    schema = f"sct_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(_plain(PG_URL), autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    sep = "&" if "?" in PG_URL else "?"
    try:
        yield f"{PG_URL}{sep}options={quote(f'-csearch_path={schema}')}"
    finally:
        with psycopg.connect(_plain(PG_URL), autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{schema}" CASCADE')


@dataclass
class Backend:
    """One kind of recorder: ``open()`` gives a recorder on the same log each time (except
    in memory, where there is only the one)."""

    name: str
    open: Callable[[], Recorder]
    shared: bool
    """Whether two recorders from ``open()`` see the same log."""
    opened: list[Recorder] = field(default_factory=list)

    def recorder(self) -> Recorder:
        rec = self.open()
        self.opened.append(rec)
        return rec

    def close(self) -> None:
        for rec in self.opened:
            rec.close()


BACKENDS = ("memory", "sqlite-file", "sqlite-memory", "postgresql")


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    name = str(request.param)
    if name == "memory":
        single = InMemoryRecorder()
        result = Backend(name, lambda: single, shared=False)
    elif name == "sqlite-file":
        path = tmp_path / "log.db"
        result = Backend(name, lambda: SqlLog.open(str(path)), shared=True)
    elif name == "sqlite-memory":
        result = Backend(name, lambda: SqlLog.open("sqlite://"), shared=False)
    else:
        url = request.getfixturevalue("pg_url")
        result = Backend(name, lambda: SqlLog.open(url), shared=True)
    try:
        yield result
    finally:
        result.close()


@pytest.fixture(params=("sqlite-file", "postgresql"))
def sql_db(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A ``--db`` value for a SQL log: a SQLite file path, or a PostgreSQL URL."""
    if request.param == "sqlite-file":
        return str(tmp_path / "log.db")
    return str(request.getfixturevalue("pg_url"))
