"""One PostgreSQL exchange of several statements, sent through libpq itself.

The hot append on PostgreSQL (:meth:`~sensorimotor.store.log.SqlLog.append` of a step or a
burst) is BEGIN, the table lock, one INSERT of column arrays and COMMIT in one simple-query
message: one round trip.  psycopg's ``ClientCursor`` can send that, but it binds every value
in Python (adapting, quoting and joining them) and then walks its cursor machinery for the
four results: three quarters of the append's client CPU.  Here the values are the append's
own column arrays, written as literals once (integers as array literals, text through
libpq's ``PQescapeLiteral``), the message is handed to ``PQsendQuery`` and the results
collected by psycopg's own non-blocking wait (which releases the interpreter's lock while
the server works, as every psycopg query does).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

_HOLE = "%s"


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

    escape, encoding = Escaping(dbapi.pgconn).escape_literal, dbapi.info.encoding
    items = [b"NULL" if value is None else escape(value.encode(encoding)) for value in values]
    return b"ARRAY[" + b",".join(items) + b"]"


def exchange(dbapi: Any, query: bytes) -> list[list[tuple[bytes | None, ...]]]:
    """Send ``query`` (statements separated by ``;``) as one simple-query message on the
    psycopg connection ``dbapi`` and return each statement's rows (as text bytes).

    The first failing statement's error is raised as psycopg raises it; the server skips
    the statements after it, and a transaction opened by the message is then left
    aborted for the caller to roll back."""
    from psycopg import errors, pq
    from psycopg.generators import execute

    with dbapi.lock:
        pgconn = dbapi.pgconn
        pgconn.send_query(query)
        results = dbapi.wait(execute(pgconn))
    out: list[list[tuple[bytes | None, ...]]] = []
    for res in results:
        if res.status == pq.ExecStatus.FATAL_ERROR:
            raise errors.error_from_result(res, encoding=dbapi.info.encoding)
        out.append(
            [
                tuple(res.get_value(row, col) for col in range(res.nfields))
                for row in range(res.ntuples)
            ]
        )
    return out


def numbered(text: str) -> str:
    """``text`` with its ``%s`` holes as the parameters ``$1``, ``$2``, ... of a PREPARE."""
    parts = text.split(_HOLE)
    return parts[0] + "".join(f"${k}{part}" for k, part in enumerate(parts[1:], 1))


class PreparedStep:
    """A one-message transaction around one statement that the server prepares once per
    connection: ``BEGIN; ...; EXECUTE name(literals); COMMIT``.

    Planning the append's INSERT (its guard's subqueries, the unnest, the grouping) took the
    server about as long as executing it; prepared, and with the generic plan forced for the
    transaction (``plan_cache_mode``; a custom plan would be made afresh at every EXECUTE), it
    is planned once.  The first step on a connection carries the PREPARE in the same message
    (still one round trip); the name is this object's own, so that two logs on one
    connection never meet.  Where a step failed, whether the statement exists is looked up
    before the next; where it is gone (a ``DEALLOCATE`` by someone else), it is prepared
    again and the step sent once more."""

    def __init__(self, name: str, prefix: str, body: str, suffix: str) -> None:
        holes = Template(body).holes
        self.name = f"{name}_{uuid.uuid4().hex[:12]}"
        self.body = body
        self.prepare = f"PREPARE {self.name} AS {numbered(body)}".encode()
        self.template = Template(
            f"{prefix}; SET LOCAL plan_cache_mode = force_generic_plan; "
            f"EXECUTE {self.name}({', '.join([_HOLE] * holes)}); {suffix}"
        )
        self._begin, self._rest = b"BEGIN; ", self.template.parts[0]
        if not self._rest.startswith(self._begin):
            raise ValueError(f"a prepared step begins its transaction itself: {prefix!r}")
        self._on: Any = None  # the connection it is prepared on
        self._unsure: Any = None  # a connection where a failed step left that unknown

    def run(
        self, dbapi: Any, literals: Sequence[bytes], *, again: bool = True
    ) -> list[list[tuple[bytes | None, ...]]]:
        """:func:`exchange` of the step with ``literals``: the results of :attr:`template`'s
        statements (a PREPARE sent along adds none)."""
        from psycopg import errors

        if self._unsure is dbapi:
            self._look(dbapi)
        message = self.template.fill(literals)
        first = self._on is not dbapi
        if first:  # BEGIN; PREPARE ...; the rest
            message = self._begin + self.prepare + b"; " + message[len(self._begin) :]
        try:
            results = exchange(dbapi, message)
        except errors.InvalidSqlStatementName:
            self._on = None
            if not again:
                raise
            exchange(dbapi, b"ROLLBACK")
            return self.run(dbapi, literals, again=False)
        except BaseException:
            self._on, self._unsure = None, dbapi
            raise
        self._on = dbapi
        if first:
            del results[1]
        return results

    def _look(self, dbapi: Any) -> None:
        """After a failed step: whether the statement is prepared on ``dbapi``."""
        find = b"SELECT 1 FROM pg_prepared_statements WHERE name = '%s'" % self.name.encode()
        self._on = dbapi if exchange(dbapi, find)[0] else None
        self._unsure = None
