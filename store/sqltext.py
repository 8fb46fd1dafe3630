"""Driver-level SQL of the hot paths, per dialect (SQLite ``?``, psycopg ``%s`` markers)."""

from __future__ import annotations

from dataclasses import dataclass, replace

COLUMNS = ("stream", "ep", "kind", "v", "t", "x", "label", "dig", "at", "payload")
"""The columns an append writes, in the order of its row tuples."""


@dataclass(frozen=True, slots=True)
class Statements:
    begin_write: str
    commit: str
    rollback: str
    insert_event: str
    insert_stream: str
    select_stream: str
    insert_label: str
    select_label: str
    max_ep: str
    progressed: str
    opening: str
    stream_head: str
    """The position of a stream: the seq of its last row (index sct_events_stream)."""
    moved: str
    """(stream, last seq) of each stream with rows after a seq."""
    max_seq: str = "SELECT max(seq) FROM sct_events"
    heads: str | None = None
    """Where the dialect has arrays: the position of each stream of an array of ids, and
    (stream 0) the log's last seq, in one statement."""
    insert_columns: str | None = None
    """Where the dialect has one: an INSERT of many rows given as one array per column (in
    the order of :data:`COLUMNS`), stored in the arrays' order; one statement for a batch,
    whose rows are (stream, rows stored, the last seq stored) of each stream with a row stored."""
    insert_columns_if_at: str | None = None
    """:attr:`insert_columns` that stores the rows only while each stream of an array of ids
    is at the position of a second array (two more parameters first: the ids, the positions);
    its rows as :attr:`insert_columns`' and one more, (0, 1 where the positions held, the
    log's last seq before the rows)."""


def _marks(mark: str, n: int) -> str:
    return ", ".join([mark] * n)


def _build(mark: str, begin: str, ignore_prefix: str, ignore_suffix: str) -> Statements:
    cols = ", ".join(COLUMNS)
    return Statements(
        begin_write=begin,
        commit="COMMIT",
        rollback="ROLLBACK",
        insert_event=(
            f"INSERT {ignore_prefix}INTO sct_events ({cols}) "
            f"VALUES ({_marks(mark, len(COLUMNS))}){ignore_suffix}"
        ),
        insert_stream=(
            f"INSERT {ignore_prefix}INTO sct_streams (run, agent) VALUES ({mark}, {mark})"
            f"{ignore_suffix}"
        ),
        select_stream=f"SELECT id FROM sct_streams WHERE run = {mark} AND agent = {mark}",
        insert_label=(
            f"INSERT {ignore_prefix}INTO sct_labels (label) VALUES ({mark}){ignore_suffix}"
        ),
        select_label=f"SELECT id FROM sct_labels WHERE label = {mark}",
        max_ep=f"SELECT max(ep) FROM sct_events WHERE stream = {mark}",
        progressed=(
            f"SELECT 1 FROM sct_events WHERE stream = {mark} AND ep = {mark} AND t >= 1 "
            f"AND kind = {mark} LIMIT 1"
        ),
        stream_head=f"SELECT max(seq) FROM sct_events WHERE stream = {mark}",
        moved=f"SELECT stream, max(seq) FROM sct_events WHERE seq > {mark} GROUP BY stream",
        opening=(
            f"SELECT x, label, dig FROM sct_events WHERE stream = {mark} AND ep = {mark} "
            f"AND kind = {mark} AND t = 0 ORDER BY seq DESC LIMIT 1"
        ),
    )


_PG_TYPES = ("int", "int", "smallint", "smallint", "bigint", "bigint", "int", "bigint", "bigint")
_PG_UNNEST = (
    f"INSERT INTO sct_events ({', '.join(COLUMNS)}) "
    f"SELECT {', '.join(f'u.{c}' for c in COLUMNS)} FROM unnest("
    + ", ".join([f"%s::{t}[]" for t in _PG_TYPES] + ["%s::text[]"])
    + f") WITH ORDINALITY AS u({', '.join(COLUMNS)}, n)"
)
_PG_STORED = (
    " ORDER BY u.n ON CONFLICT DO NOTHING RETURNING seq, stream) "
    "SELECT stream, count(*), max(seq) FROM stored GROUP BY stream"
)
_PG_INSERT_COLUMNS = f"WITH stored AS ({_PG_UNNEST}{_PG_STORED}"
_PG_INSERT_COLUMNS_IF_AT = (
    "WITH here AS (SELECT bool_and(coalesce((SELECT max(e.seq) FROM sct_events e "
    "WHERE e.stream = h.sid), 0) = h.head) AS held, (SELECT max(seq) FROM sct_events) AS last "
    "FROM unnest(%s::int[], %s::bigint[]) AS h(sid, head)), "
    f"stored AS ({_PG_UNNEST}, here WHERE here.held{_PG_STORED} "
    "UNION ALL SELECT 0, here.held::int, coalesce(here.last, 0) FROM here"
)

STATEMENTS: dict[str, Statements] = {
    "sqlite": _build("?", "BEGIN IMMEDIATE", "OR IGNORE ", ""),
    # psycopg opens the transaction itself; the lock (the store's write lock) makes seq order
    # equal commit order, and the check of an append's expected positions race-free
    "postgresql": replace(
        _build("%s", "LOCK TABLE sct_events IN EXCLUSIVE MODE", "", " ON CONFLICT DO NOTHING"),
        insert_columns=_PG_INSERT_COLUMNS,
        insert_columns_if_at=_PG_INSERT_COLUMNS_IF_AT,
        heads=(
            "SELECT u.sid, (SELECT max(e.seq) FROM sct_events e WHERE e.stream = u.sid) "
            "FROM unnest(%s::int[]) AS u(sid) UNION ALL SELECT 0, max(seq) FROM sct_events"
        ),
    ),
}
