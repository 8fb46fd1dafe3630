"""A slice of the log for export: events with their seq and wall-clock time, filtered.

``sct log export`` (JSON Lines and MCAP) takes the events of a :class:`LogSlice`: optionally
one run and/or agent, some kinds, a seq range and a range of wall-clock times (the ``at``
column: when the event was committed, unix milliseconds; not part of the event). Every
filter is checked when the slice is made, with a one-line error naming what is allowed.

:func:`read_slice` reads a slice of an :class:`~sensorimotor.store.log.SqlLog` in seq order, in
pages, with every filter in the query; the archived events (:mod:`sensorimotor.store.archive`)
come first, read from their segments.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import bindparam, text

from sct_model.events import Event
from sensorimotor.store.archive import archived_rows, archived_through
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import READ_PAGE, SqlLog
from sensorimotor.store.recorder import stored_from_row
from sensorimotor.store.schema import KIND_CODES

__all__ = ["LogSlice", "TimedEvent", "parse_kinds", "read_slice"]


@dataclass(frozen=True, slots=True)
class TimedEvent:
    """An event with its position in the log and its commit time (unix ms)."""

    seq: int
    at_ms: int
    event: Event


@dataclass(frozen=True)
class LogSlice:
    """Which events to take: every filter left None takes everything.

    ``first_seq``/``last_seq`` and ``since_ms``/``until_ms`` are inclusive bounds.
    """

    run: str | None = None
    agent: str | None = None
    kinds: frozenset[str] | None = None
    first_seq: int | None = None
    last_seq: int | None = None
    since_ms: int | None = None
    until_ms: int | None = None

    def __post_init__(self) -> None:
        if self.kinds is not None:
            unknown = sorted(set(self.kinds) - set(KIND_CODES))
            if unknown or not self.kinds:
                raise LogError(
                    f"event kind(s) {', '.join(unknown) or '(none)'}; "
                    f"allowed: {', '.join(KIND_CODES)}"
                )
        for name in ("first_seq", "last_seq"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise LogError(f"{name} {value}; allowed: an integer >= 0")
        lo, hi = self.first_seq, self.last_seq
        if lo is not None and hi is not None and lo > hi:
            raise LogError(f"seq range {lo}..{hi} is empty")
        since, until = self.since_ms, self.until_ms
        if since is not None and until is not None and since > until:
            raise LogError("time range: the start is after the end")

    def streams_only(self) -> LogSlice:
        """The same run and agent filters, nothing else (the streams this slice is cut from)."""
        return LogSlice(run=self.run, agent=self.agent)

    def keeps(self, item: TimedEvent) -> bool:
        """Whether ``item`` belongs to the slice."""
        event = item.event
        return (
            (self.run is None or event.run == self.run)
            and (self.agent is None or event.agent == self.agent)
            and (self.kinds is None or event.kind in self.kinds)
            and (self.first_seq is None or item.seq >= self.first_seq)
            and (self.last_seq is None or item.seq <= self.last_seq)
            and (self.since_ms is None or item.at_ms >= self.since_ms)
            and (self.until_ms is None or item.at_ms <= self.until_ms)
        )


def parse_kinds(text_value: str) -> frozenset[str]:
    """``"obs,action"`` as a set of kinds; :class:`LogError` for an empty item or unknown kind."""
    items = [part.strip() for part in text_value.split(",")]
    if any(not item for item in items):
        raise LogError(f"--kind {text_value!r}; allowed: comma-separated kinds, e.g. obs,action")
    return LogSlice(kinds=frozenset(items)).kinds or frozenset()


def read_slice(log: SqlLog, part: LogSlice | None = None) -> Iterator[TimedEvent]:
    """The events of ``part`` (default: the whole log) in seq order, with seq and time."""
    for page in read_pages(log, part):
        names, labels = page.streams, page.labels
        for row in page.rows:
            stored = stored_from_row(row[:9], names, labels)
            yield TimedEvent(stored.seq, int(row[9]), stored.event)


@dataclass(frozen=True, slots=True)
class Page:
    """Rows ``(seq, stream, kind, v, t, x, label, payload, ep, at)`` of ``sct_events`` in seq
    order, with the names of their streams and labels as read with them."""

    rows: Sequence[Sequence[Any]]
    streams: Mapping[int, tuple[str, str]]
    labels: Mapping[int, str]


def read_pages(log: SqlLog, part: LogSlice | None = None) -> Iterator[Page]:
    """The rows of :func:`read_slice`, a page at a time, not yet made events."""
    part = part if part is not None else LogSlice()
    with log.read_tx() as conn:
        wanted = log.select_streams(conn, part.run, part.agent)
        last = int(conn.exec_driver_sql("SELECT max(seq) FROM sct_events").scalar() or 0)
    if wanted == []:
        return
    hi = last if part.last_seq is None else min(part.last_seq, last)
    where = ["seq > :lo", "seq <= :hi"]
    params: dict[str, Any] = {"hi": hi, "n": READ_PAGE}
    expanding = []
    if wanted is not None:
        where.append("stream IN :streams")
        params["streams"] = wanted
        expanding.append("streams")
    if part.kinds is not None:
        where.append("kind IN :kinds")
        params["kinds"] = sorted(KIND_CODES[k] for k in part.kinds)
        expanding.append("kinds")
    if part.since_ms is not None:
        where.append("at >= :since")
        params["since"] = part.since_ms
    if part.until_ms is not None:
        where.append("at <= :until")
        params["until"] = part.until_ms
    stmt = text(
        "SELECT seq, stream, kind, v, t, x, label, payload, ep, at FROM sct_events WHERE "
        + " AND ".join(where)
        + " ORDER BY seq LIMIT :n"
    )
    if expanding:
        stmt = stmt.bindparams(*(bindparam(name, expanding=True) for name in expanding))
    position = max((part.first_seq or 1) - 1, 0)
    while position < hi:
        with log.read_tx() as conn:
            archived = archived_through(conn)  # the rows up to it are in the archive
            page = (
                conn.execute(stmt, {**params, "lo": position}).all() if archived <= position else []
            )
            names = log.stream_names(conn)
            labels = log.label_names(conn)
        if archived > position:
            upto = min(archived, hi)
            yield from _archived_pages(log, part, wanted, position, upto, names, labels)
            position = upto
            continue
        if not page:
            return
        yield Page(page, names, labels)
        position = int(page[-1][0])


def _archived_pages(
    log: SqlLog,
    part: LogSlice,
    wanted: list[int] | None,
    lo: int,
    hi: int,
    names: Mapping[int, tuple[str, str]],
    labels: Mapping[int, str],
) -> Iterator[Page]:
    """The pages of the archived rows ``lo < seq <= hi`` of ``part``, a page a segment."""
    kinds = None if part.kinds is None else [KIND_CODES[k] for k in part.kinds]
    for rows in archived_rows(
        log,
        lo,
        hi,
        streams=wanted,
        kinds=kinds,
        since_ms=part.since_ms,
        until_ms=part.until_ms,
    ):
        if len(rows):
            yield Page(list(rows.tuples()), names, labels)
