"""The recorder interface of the log, and the in-memory recorder beside the SQL one.

A recorder appends batches of events (one transaction each, idempotent) and reads them back in
``seq`` order, all or since a position.  :class:`sensorimotor.store.log.SqlLog` is the
SQLAlchemy one; :class:`InMemoryRecorder` keeps the same promises in a list, for tests and
experiments.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from sct_model.events import Event
from sensorimotor.store.codec import EpisodeCounter, RowParts, decode, encode
from sensorimotor.store.errors import BrokenEvent, LogError


@dataclass(frozen=True, slots=True)
class StoredEvent:
    """An event with its position in the log."""

    seq: int
    event: Event


@dataclass(frozen=True, slots=True)
class Receipt:
    """What a committed append did: events newly stored, duplicates skipped, the last seq."""

    stored: int
    duplicates: int
    last_seq: int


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

    def append(self, events: Sequence[Event]) -> Receipt:
        """Store ``events`` in one transaction, in order; an event already in the log (same
        idempotency key) is skipped.  All or nothing: on error nothing is stored."""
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
        self.closed = False

    def __enter__(self) -> InMemoryRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def append(self, events: Sequence[Event]) -> Receipt:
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
        return Receipt(len(staged), len(events) - len(staged), seq)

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
