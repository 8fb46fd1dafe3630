"""A PostgreSQL transaction of several statements in one message, sent through libpq itself.

The hot append on PostgreSQL (:meth:`~sensorimotor.store.log.SqlLog.append` of a step or a
burst) is the table lock and one INSERT of column arrays in one transaction and one round
trip.  Three things make it cheap:

- **one message, one implicit transaction**: the statements go as one simple-query message
  without BEGIN or COMMIT; the server runs such a message as one transaction, committed at
  its end (before it answers) and rolled back as a whole where a statement fails, so that no
  aborted transaction is left on the connection.  libpq's ``PQexec`` sends it and waits with
  the interpreter's lock released, and returns the last statement's result (or the error);
- **values as literals, written once**: integer columns as array literals, text through
  libpq's ``PQescapeLiteral`` (psycopg's ``ClientCursor`` adapted and quoted every value in
  Python, most of the append's client CPU);
- **prepared once per connection, generic plan**: planning the INSERT (its guard's
  subqueries, the unnest, the grouping) took the server as long as running it; PostgreSQL
  plans a prepared statement afresh at each EXECUTE (a custom plan) unless told otherwise, so
  the step sets ``plan_cache_mode`` for its transaction.

bench/bench_pg_step.py times each of these against a bare INSERT.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

_HOLE = "%s"

Rows = list[tuple[bytes | None, ...]]
"""A result's rows, each value as the server's text (None for NULL)."""


class Template:
    """A query text with ``%s`` holes, split once, whose holes take SQL literals."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.parts = [part.encode() for part in text.split(_HOLE)]

    @property
    def holes(self) -> int:
        return len(self.parts) - 1

    def fill(self, literals: Sequence[bytes]) -> bytes:
        """The query with each hole replaced by one of ``literals`` (already SQL)."""
        if len(literals) != self.holes:
            raise ValueError(f"{self.holes} values wanted, {len(literals)} given")
        out = [self.parts[0]]
        for literal, part in zip(literals, self.parts[1:], strict=True):
            out.append(literal)
            out.append(part)
        return b"".join(out)


def int_array(values: Sequence[int]) -> bytes:
    """An integer array literal, ``'{1,2,3}'`` (integers carry nothing to quote)."""
    return ("'{" + ",".join(map(str, map(int, values))) + "}'").encode()


def text_array(dbapi: Any, values: Sequence[str | None]) -> bytes:
    """A text array of ``values`` (None as NULL), each escaped by libpq for this
    connection (its encoding and ``standard_conforming_strings``)."""
    if all(value is None for value in values):
        return ("'{" + ",".join(["NULL"] * len(values)) + "}'").encode()
    from psycopg.pq import Escaping

    if any(value is not None and "\x00" in value for value in values):
        # (libpq's escaping would stop at it, silently: PostgreSQL's text cannot hold one)
        raise ValueError("a text value holds a NUL character, which PostgreSQL cannot store")
    escape, encoding = Escaping(dbapi.pgconn).escape_literal, dbapi.info.encoding
    items = [b"NULL" if value is None else escape(value.encode(encoding)) for value in values]
    return b"ARRAY[" + b",".join(items) + b"]"


def transact(dbapi: Any, query: bytes) -> Rows:
    """Run ``query`` (statements separated by ``;``, no BEGIN or COMMIT) as one message and
    one transaction on the psycopg connection ``dbapi``, idle before; the last statement's
    rows once it is committed.  A failing statement's error is raised as psycopg raises it,
    with nothing of the message kept."""
    from psycopg import errors, pq

    with dbapi.lock:
        res = dbapi.pgconn.exec_(query)
    if res.status == pq.ExecStatus.FATAL_ERROR:
        raise errors.error_from_result(res, encoding=dbapi.info.encoding)
    if res.status not in (pq.ExecStatus.TUPLES_OK, pq.ExecStatus.COMMAND_OK):
        raise errors.InterfaceError(f"unexpected result {res.status.name} of {query[:60]!r}")
    return [
        tuple(res.get_value(row, col) for col in range(res.nfields)) for row in range(res.ntuples)
    ]


def numbered(text: str) -> str:
    """``text`` with its ``%s`` holes as the parameters ``$1``, ``$2``, ... of a PREPARE."""
    parts = text.split(_HOLE)
    return parts[0] + "".join(f"${k}{part}" for k, part in enumerate(parts[1:], 1))


class PreparedStep:
    """``prefix; EXECUTE name(literals)`` as one transaction (:func:`transact`), where
    ``name`` is ``body`` prepared on the connection with the generic plan.

    The first step on a connection carries the PREPARE in the same message (still one round
    trip); the name is this object's own, so that two logs on one connection never meet.
    After a failed step, whether the statement exists is looked up before the next; where it
    is gone (a ``DEALLOCATE`` by someone else), it is prepared again and the step sent once
    more (a failed message keeps nothing, so that is safe)."""

    def __init__(self, name: str, prefix: str, body: str) -> None:
        holes = Template(body).holes
        self.name = f"{name}_{uuid.uuid4().hex[:12]}"
        self.body = body
        self.prepare = f"PREPARE {self.name} AS {numbered(body)}; ".encode()
        self._prefix = f"{prefix}; ".encode()
        self.template = Template(
            f"{prefix}; SET LOCAL plan_cache_mode = force_generic_plan; "
            f"EXECUTE {self.name}({', '.join([_HOLE] * holes)})"
        )
        self._on: Any = None  # the connection it is prepared on
        self._unsure: Any = None  # a connection where a failed step left that unknown

    def run(self, dbapi: Any, literals: Sequence[bytes], *, again: bool = True) -> Rows:
        """The statement's rows for ``literals``, committed."""
        from psycopg import errors

        if self._unsure is dbapi:
            self._look(dbapi)
        message = self.template.fill(literals)
        if self._on is not dbapi:  # after the prefix (the lock): a PREPARE of an INSERT takes
            # the table's row lock, and two writers that both held it before asking for the
            # table lock would deadlock
            cut = len(self._prefix)
            message = message[:cut] + self.prepare + message[cut:]
        try:
            rows = transact(dbapi, message)
        except errors.InvalidSqlStatementName:
            self._on = None
            if not again:
                raise
            return self.run(dbapi, literals, again=False)
        except BaseException:
            self._on, self._unsure = None, dbapi
            raise
        self._on = dbapi
        return rows

    def _look(self, dbapi: Any) -> None:
        """After a failed step: whether the statement is prepared on ``dbapi``."""
        find = b"SELECT 1 FROM pg_prepared_statements WHERE name = '%s'" % self.name.encode()
        self._on = dbapi if transact(dbapi, find) else None
        self._unsure = None
