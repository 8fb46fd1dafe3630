"""The recorder interface of the log, and the in-memory recorder beside the SQL one.

A recorder appends batches of events (one transaction each, idempotent) and reads them back in
``seq`` order, all or since a position.  :class:`sensorimotor.store.log.SqlLog` is the
SQLAlchemy one; :class:`InMemoryRecorder` keeps the same promises in a list, for tests and
experiments.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from sct_model.events import Event
from sensorimotor.store.codec import EpisodeCounter, RowParts, decode, encode
from sensorimotor.store.errors import BrokenEvent, ConcurrencyConflict, LogError

Stream = tuple[str, str]
"""A stream of the log: (run, agent)."""

NO_STREAM = 0
"""The expected position of a stream that has no event in the log yet."""


@dataclass(frozen=True, slots=True)
class StoredEvent:
    """An event with its position in the log."""

    seq: int
    event: Event


@dataclass(frozen=True, slots=True)
class Receipt:
    """What a committed append did: events newly stored, duplicates skipped, the last seq.

    ``positions``: the position of each stream of the batch after it (the seq of the
    stream's last event in the log), what the writer names as ``expected`` next time.
    ``preceding``: the log's last seq just before this append's rows, read under the write
    lock; a writer whose previous append ended at seq P finds the rows other writers stored
    meanwhile in ``(P, preceding]`` (:func:`others_since`)."""

    stored: int
    duplicates: int
    last_seq: int
    positions: Mapping[Stream, int] = field(default_factory=dict)
    preceding: int = 0


def stored_from_row(
    row: Sequence[Any], streams: Mapping[int, tuple[str, str]], labels: Mapping[int, str]
) -> StoredEvent:
    """A row ``(seq, stream, kind, v, t, x, label, payload, ep)`` of ``sct_events`` as an
    event."""
    seq, sid, kind, v, t, x, lid, payload, ep = row
    try:
        run, agent = streams[int(sid)]
        label = labels[int(lid)] if lid else None
    except KeyError:
        why = f"stream {sid} or label {lid} is not in the log"
        raise BrokenEvent(f"event seq {seq}: {why}") from None
    return StoredEvent(
        int(seq),
        decode(
            seq=int(seq),
            kind=int(kind),
            v=int(v),
            t=int(t),
            x=int(x),
            label=label,
            payload=payload,
            run=run,
            agent=agent,
            ep=int(ep),
        ),
    )


@runtime_checkable
class Recorder(Protocol):
    """Append batches, read in seq order (all, since a seq, up to a seq)."""

    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        """Store ``events`` in one transaction, in order; an event already in the log (same
        idempotency key) is skipped.  All or nothing: on error nothing is stored.

        ``expected``: the position the writer expects of every stream of the batch (the seq
        of its last event, :data:`NO_STREAM` for none), checked in the same transaction, under
        the write lock, as the append: where one differs, :class:`ConcurrencyConflict` and
        nothing is stored (the write discipline, docs/store.md).  None: no check."""
        ...

    def read(
        self,
        since: int = 0,
        upto: int | None = None,
        *,
        run: str | None = None,
        agent: str | None = None,
    ) -> Iterator[StoredEvent]:
        """Events with ``since < seq <= upto`` in seq order, optionally of one run / agent."""
        ...

    def last_seq(self) -> int:
        """The seq of the last stored event (0 for an empty log)."""
        ...

    def close(self) -> None:
        """Release the recorder; safe to call twice."""
        ...


Key = tuple[str, str, int, int, int, int, str | None, int]
"""(run, agent, episode, t, kind, x, label, digest): the idempotency key of an event."""


def event_key(event: Event, parts: RowParts, ep: int) -> Key:
    """The idempotency key: stream, episode and every stored column of the event."""
    return (event.run, event.agent, ep, parts.t, parts.kind, parts.x, parts.label, parts.dig)


class InMemoryRecorder:
    """A recorder in a Python list, with the same ordering, duplicate and batch promises."""

    def __init__(self) -> None:
        self._events: list[StoredEvent] = []
        self._keys: set[Key] = set()
        self._stored_state: dict[tuple[str, str], EpisodeCounter] = {}
        self._heads: dict[Stream, int] = {}
        self.closed = False

    def __enter__(self) -> InMemoryRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        streams = streams_of(events, expected)
        if expected is not None:
            conflicts = {
                s: (want, self._heads.get(s, NO_STREAM))
                for s, want in expected.items()
                if self._heads.get(s, NO_STREAM) != want
            }
            if conflicts:
                raise ConcurrencyConflict(conflicts, self.last_seq())
        preceding = self.last_seq()
        counters: dict[tuple[str, str], EpisodeCounter] = {}
        staged: list[tuple[Key, Event]] = []
        batch_keys: set[Key] = set()
        for event in events:  # everything is computed before anything is stored
            parts = encode(event)
            stream = (event.run, event.agent)
            counter = counters.get(stream)
            if counter is None:
                counter = self._stored_state.get(stream, EpisodeCounter()).copy()
                counters[stream] = counter
            ident = (parts.x, parts.label, parts.dig)
            ep = counter.place(parts.kind, parts.t, ident)
            check_episode(event, ep)
            key = event_key(event, parts, ep)
            if key in self._keys or key in batch_keys:
                continue
            batch_keys.add(key)
            staged.append((key, event))
        seq = self.last_seq()
        for key, event in staged:
            seq += 1
            self._events.append(StoredEvent(seq, event))
            self._keys.add(key)
            state = self._stored_state.setdefault((key[0], key[1]), EpisodeCounter())
            state.note_stored(key[2], key[4], key[3], (key[5], key[6], key[7]))
            self._heads[(key[0], key[1])] = seq
        positions = {s: self._heads.get(s, NO_STREAM) for s in streams}
        return Receipt(len(staged), len(events) - len(staged), seq, positions, preceding)

    def read(
        self,
        since: int = 0,
        upto: int | None = None,
        *,
        run: str | None = None,
        agent: str | None = None,
    ) -> Iterator[StoredEvent]:
        for stored in list(self._events[max(since, 0) :]):
            if upto is not None and stored.seq > upto:
                break
            if run is not None and stored.event.run != run:
                continue
            if agent is not None and stored.event.agent != agent:
                continue
            yield stored

    def last_seq(self) -> int:
        return self._events[-1].seq if self._events else 0

    def close(self) -> None:
        self.closed = True


def check_episode(event: Event, ep: int) -> None:
    """An action that names its episode must fall into that episode of its stream."""
    episode = getattr(event, "episode", None)
    if episode is not None and episode != ep:
        raise LogError(
            f"action t={getattr(event, 't', '?')} of agent {event.agent!r} names episode "
            f"{episode}, but it follows episode {ep} of its stream"
        )


def now_ms() -> int:
    """Wall-clock time in unix milliseconds (the ``at`` column)."""
    return time.time_ns() // 1_000_000


def streams_of(events: Sequence[Event], expected: Mapping[Stream, int] | None) -> list[Stream]:
    """The streams of ``events`` and of ``expected``, in first-seen order; ``ValueError``
    where ``expected`` is given but names no position for a stream of the batch."""
    out: dict[Stream, None] = {}
    for event in events:
        out[(event.run, event.agent)] = None
    if expected is not None:
        missing = [s for s in out if s not in expected]
        if missing:
            run, agent = missing[0]
            raise ValueError(
                f"the append names no expected position for run {run!r}, agent {agent!r} "
                "(name every stream of the batch, NO_STREAM for a new one)"
            )
        for stream in expected:
            out[stream] = None
    return list(out)


def others_since(recorder: Recorder, seen: int, receipt: Receipt) -> Iterator[StoredEvent]:
    """The events other writers stored after seq ``seen`` (where this writer's previous
    append ended) and before ``receipt``'s append: ``(seen, receipt.preceding]``."""
    if receipt.preceding > seen:
        yield from recorder.read(seen, receipt.preceding)
