"""The write-time rule of the log: an event is stored only if the fold takes it.

:class:`CheckedLog` wraps any recorder.  Before a batch is appended, every event goes through
a :class:`~sct_model.fold.Gate` (the positions of the fold, :meth:`Position.admit`, without
the models) after everything stored before it in its stream: new events are appended, in one
transaction; duplicates are skipped; a refused event refuses the whole batch
(:class:`Refused`, naming the event and why) and nothing is stored.  ``sct log import`` and the
recorder API write through it; the service and the experiments fold each event themselves
before they append it (the same rule, on their own fold).

A stream's position is read from the log the first time a batch touches it (events the fold
refuses there, in a log written before this rule, are skipped as a replay skips them), with
the seq of its last event; the append names those seqs as the positions it expects (the
write discipline), so that it is checked, in the append's own transaction under the write
lock, that no other writer moved the streams since they were read.  Where one did
(:class:`ConcurrencyConflict`), the streams are read again and the batch is checked anew
after what the other writer stored: it is then a duplicate, or follows, or is refused.  A
batch that holds a stream from its ``run`` event while the log has that stream already (an
export imported again, or a longer export of the same run) is compared with the stored stream
from its start: the events they have in common are duplicates, the rest must follow the
stored stream.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import replace

from sct_model.events import ActionEvent, Event, RunEvent
from sct_model.fold import FoldError, Gate, Position
from sensorimotor.store.errors import ConcurrencyConflict, LogError
from sensorimotor.store.recorder import NO_STREAM, Receipt, Recorder, StoredEvent, Stream

TRIES = 5
"""How often an append is checked anew after other writers moved its streams."""


class Refused(LogError):
    """An event of a batch that the fold does not take; ``index`` is its place in the batch."""

    def __init__(self, index: int, event: Event, reason: str) -> None:
        super().__init__(
            f"event {index + 1} of the batch ({event.kind} of run {event.run!r}, "
            f"agent {event.agent!r}): {reason}"
        )
        self.index = index
        self.event = event
        self.reason = reason


def same_event(stored: Event, new: Event) -> bool:
    """Whether ``new`` is ``stored`` (an action that names no episode matches any)."""
    if isinstance(new, ActionEvent) and isinstance(stored, ActionEvent) and new.episode is None:
        new = replace(new, episode=stored.episode)
    return new == stored


class CheckedLog:
    """A recorder that stores only what the fold takes (module docstring)."""

    def __init__(self, recorder: Recorder) -> None:
        self.inner = recorder
        self.gate = Gate()
        self._loaded: set[Stream] = set()
        self.heads: dict[Stream, int] = {}
        """The position of each loaded stream: the seq of its last event in the log."""
        self._undo: dict[Stream, Position | None] = {}

    def __enter__(self) -> CheckedLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- the rule -----------------------------------------------------------------------
    def _stored(self, stream: Stream) -> tuple[list[Event], int, int]:
        """The events of ``stream`` in the log that the fold takes, in seq order, the
        stream's position (the seq of its last event) as read, and how many the fold
        refuses."""
        gate = Gate()
        out: list[Event] = []
        head = NO_STREAM
        skipped = 0
        for stored in self.inner.read(run=stream[0], agent=stream[1]):
            head = stored.seq
            try:
                if gate.admit(stored.event):
                    out.append(stored.event)
            except FoldError:
                skipped += 1
        return out, head, skipped

    def _load(self, stream: Stream, read: tuple[list[Event], int, int] | None = None) -> None:
        """The position of ``stream`` after the log's events of it (those of ``read``, a
        :meth:`_stored` of it, where given)."""
        if stream in self._loaded and read is None:
            return
        self._loaded.add(stream)
        self.gate.positions.pop(stream, None)
        events, self.heads[stream], _refused = read if read is not None else self._stored(stream)
        for event in events:
            self.gate.admit(event)

    def position(self, stream: Stream) -> Position | None:
        """Where ``stream`` stands as this log read it (None: it has no run yet)."""
        self._load(stream)
        return self.gate.positions.get(stream)

    def admit(self, events: Sequence[Event]) -> list[Event]:
        """The new events of ``events`` (the gate moves on past them), or :class:`Refused`
        (nothing moves).  Call :meth:`undo` if they could not be stored after all."""
        streams: dict[Stream, list[int]] = {}
        for index, event in enumerate(events):
            streams.setdefault((event.run, event.agent), []).append(index)
        known: set[int] = set()  # indexes of events the log has already
        for stream, indexes in streams.items():
            self._load(stream)
            if stream in self.gate.positions and isinstance(events[indexes[0]], RunEvent):
                read = self._stored(stream)
                stored, head, _skipped = read
                if head != self.heads[stream]:  # moved since it was loaded: as read now
                    self._load(stream, read)
                for index, old in zip(indexes, stored, strict=False):
                    if not same_event(old, events[index]):
                        break
                    known.add(index)
        self._undo = {s: _copy(self.gate.positions.get(s)) for s in streams}
        fresh: list[Event] = []
        for index, event in enumerate(events):
            if index in known:
                continue
            try:
                if self.gate.admit(event):
                    fresh.append(event)
            except FoldError as exc:
                self.undo()
                raise Refused(index, event, str(exc)) from None
        return fresh

    def undo(self) -> None:
        """Put the positions back where they were before the last :meth:`admit`."""
        for stream, old in self._undo.items():
            if old is None:
                self.gate.positions.pop(stream, None)
            else:
                self.gate.positions[stream] = old
        self._undo = {}

    # -- the recorder -------------------------------------------------------------------
    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        """Append the new events of ``events`` in one transaction (all or nothing): a
        refused event raises :class:`Refused` and stores nothing.  The positions expected
        are those this log read (``expected`` adds the caller's own, checked alike); where
        another writer moved a stream meanwhile, the batch is checked again after what it
        stored, up to :data:`TRIES` times, then :class:`ConcurrencyConflict`."""
        for attempt in range(TRIES):
            fresh = self.admit(events)
            named = {(e.run, e.agent): self.heads[(e.run, e.agent)] for e in events}
            if expected is not None:
                named.update(expected)
            try:
                receipt = self.inner.append(fresh, expected=named)
            except ConcurrencyConflict as conflict:
                self.undo()
                if expected is not None or attempt == TRIES - 1:
                    raise  # the caller's own positions are out of date: it reads again
                self.forget(conflict.conflicts)
                continue
            except BaseException:
                self.undo()
                raise
            self._undo = {}
            self.heads.update(receipt.positions)
            return Receipt(
                receipt.stored,
                len(events) - receipt.stored,
                receipt.last_seq,
                receipt.positions,
                receipt.preceding,
            )
        raise AssertionError("unreachable")  # pragma: no cover

    def forget(self, streams: Iterable[Stream]) -> None:
        """Read ``streams`` from the log again at their next use (another writer moved
        them)."""
        for stream in streams:
            self._loaded.discard(stream)
            self.gate.positions.pop(stream, None)
            self.heads.pop(stream, None)

    def read(
        self,
        since: int = 0,
        upto: int | None = None,
        *,
        run: str | None = None,
        agent: str | None = None,
    ) -> Iterator[StoredEvent]:
        return self.inner.read(since, upto, run=run, agent=agent)

    def last_seq(self) -> int:
        return self.inner.last_seq()

    def close(self) -> None:
        self.inner.close()


def _copy(position: Position | None) -> Position | None:
    return None if position is None else position.copy()
