"""store/pgstep.py: a PostgreSQL transaction of several statements in one message, its values
written as literals."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from sensorimotor.store import pgstep


@pytest.fixture
def conn(pg_url: str) -> Iterator[Any]:
    import psycopg
    from sqlalchemy.engine import make_url

    url = make_url(pg_url)
    options = url.query.get("options")
    with psycopg.connect(
        host=url.host, port=url.port, user=url.username, dbname=url.database, options=options
    ) as c:
        pgstep.transact(c, b"CREATE TABLE t (id serial PRIMARY KEY, n int, s text)")
        yield c


def test_texts_come_back_as_they_went(conn: Any) -> None:
    texts = ["o'brien", "back\\slash", "semi; colon", "ü and 漢字", "", None, "--", "$1"]
    insert = pgstep.Template("INSERT INTO t (s) SELECT unnest(%s::text[]) RETURNING s")
    rows = pgstep.transact(conn, insert.fill([pgstep.text_array(conn, texts)]))
    assert [None if s is None else s.decode() for (s,) in rows] == texts


def test_a_nul_in_a_text_is_refused_not_cut(conn: Any) -> None:
    """libpq's escaping stops at a NUL without a word: the value would be stored cut short."""
    with pytest.raises(ValueError, match="NUL"):
        pgstep.text_array(conn, ["ab\x00cd"])


def test_integers_only_in_an_integer_array() -> None:
    assert pgstep.int_array([1, -2, 3]) == b"'{1,-2,3}'"
    with pytest.raises(ValueError):
        pgstep.int_array(["1); DROP TABLE t; --"])  # type: ignore[list-item]


def test_a_failing_statement_keeps_nothing_of_the_message(conn: Any) -> None:
    import psycopg

    with pytest.raises(psycopg.errors.DivisionByZero):
        pgstep.transact(conn, b"INSERT INTO t (n) VALUES (1); SELECT 1 / 0")
    assert pgstep.transact(conn, b"SELECT count(*) FROM t") == [(b"0",)]
    assert conn.info.transaction_status == psycopg.pq.TransactionStatus.IDLE


def test_a_template_takes_as_many_values_as_it_has_holes() -> None:
    template = pgstep.Template("SELECT %s, %s")
    assert template.fill([b"1", b"'a'"]) == b"SELECT 1, 'a'"
    with pytest.raises(ValueError, match="2 values wanted, 1 given"):
        template.fill([b"1"])
    assert pgstep.numbered("SELECT %s::int[], %s") == "SELECT $1::int[], $2"


def test_a_prepared_step_is_prepared_again_where_it_is_gone(conn: Any) -> None:
    step = pgstep.PreparedStep(
        "t_step", "LOCK TABLE t IN EXCLUSIVE MODE", "INSERT INTO t (n) VALUES (%s) RETURNING n"
    )
    assert step.run(conn, [b"1"]) == [(b"1",)]
    pgstep.transact(conn, b"DEALLOCATE ALL")
    assert step.run(conn, [b"2"]) == [(b"2",)]
    with pytest.raises(Exception, match="invalid input syntax"):
        step.run(conn, [b"'x'"])
    assert step.run(conn, [b"3"]) == [(b"3",)]  # looked up, still there
    assert pgstep.transact(conn, b"SELECT n FROM t ORDER BY id") == [(b"1",), (b"2",), (b"3",)]
