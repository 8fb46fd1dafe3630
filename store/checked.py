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

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, cast

import numpy as np
import numpy.typing as npt

from sct_model.events import ActionEvent, Event, Kind, ObjectEvent, ObsEvent, RewardEvent, RunEvent
from sct_model.fold import FoldError, Gate, Position
from sensorimotor.store.errors import ConcurrencyConflict, LogError
from sensorimotor.store.eventcolumns import EventColumns
from sensorimotor.store.recorder import NO_STREAM, Receipt, Recorder, StoredEvent, Stream

Ints = npt.NDArray[np.int64]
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
        (nothing moves).  Call :meth:`undo` if they could not be stored after all.

        Each stream's events are taken in order: its run, phase and end events one by one,
        each stretch of obs, action, reward and object events at once where it follows its
        position regularly (:func:`admit_columns`), else one by one; the first refused event
        of the batch (of all streams) is the one :class:`Refused` names."""
        new = self._admit(_EventRows(events))
        return [event for event, fresh in zip(events, new.tolist(), strict=True) if fresh]

    def admit_columns(self, batch: EventColumns) -> npt.NDArray[np.bool_]:
        """:meth:`admit` of the events of ``batch``: which rows are new."""
        return self._admit(_ColumnRows(batch))

    def _admit(self, rows: _Rows) -> npt.NDArray[np.bool_]:
        streams = rows.by_stream()
        known = np.zeros(len(rows), dtype=np.bool_)  # events the log has already
        for stream, indexes in streams.items():
            self._load(stream)
            if stream in self.gate.positions and isinstance(rows[int(indexes[0])], RunEvent):
                read = self._stored(stream)
                stored, head, _skipped = read
                if head != self.heads[stream]:  # moved since it was loaded: as read now
                    self._load(stream, read)
                for index, old in zip(indexes.tolist(), stored, strict=False):
                    if not same_event(old, rows[index]):
                        break
                    known[index] = True
        self._undo = {s: _copy(self.gate.positions.get(s)) for s in streams}
        new = np.zeros(len(rows), dtype=np.bool_)
        first: tuple[int, str] | None = None
        some_known = bool(known.any())
        for stream, indexes in streams.items():
            todo = indexes[~known[indexes]] if some_known else indexes
            refused = self._admit_stream(stream, todo, rows, new)
            if refused is not None and (first is None or refused[0] < first[0]):
                first = refused
        if first is not None:
            self.undo()
            index, reason = first
            raise Refused(index, rows[index], reason)
        return new

    def _admit_stream(
        self, stream: Stream, indexes: Ints, rows: _Rows, new: npt.NDArray[np.bool_]
    ) -> tuple[int, str] | None:
        """Take the rows ``indexes`` of ``stream`` in order, marking the new ones in
        ``new``; (index, why) of the first refused one (the position stops before it)."""
        gate = self.gate
        n = len(indexes)
        plain = rows.plain[indexes]
        ends = np.append(np.flatnonzero(plain[1:] != plain[:-1]) + 1, n)  # of runs of plain
        k = 0
        while k < n:
            position = gate.positions.get(stream)
            if position is not None and plain[k]:
                end = int(ends[np.searchsorted(ends, k, side="right")])
                part = indexes[k:end]
                if end - k >= MIN_STRETCH:
                    stretch = rows.stretch(part)
                    if stretch is not None and admit_columns(position, stretch):
                        new[part] = True
                        k = end
                        continue
            else:
                end = k + 1
            for i in indexes[k:end].tolist():
                try:
                    if gate.admit(rows[i]):
                        new[i] = True
                except FoldError as exc:
                    return i, str(exc)
            k = end
        return None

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
        streams = list(dict.fromkeys((e.run, e.agent) for e in events))

        def store() -> Receipt:
            fresh = self.admit(events)
            return self.inner.append(fresh, expected=self._expected(streams, expected))

        return self._append(store, streams, len(events), expected)

    def append_columns(self, batch: EventColumns) -> Receipt:
        """:meth:`append` of the events of ``batch``; a recorder that stores columns
        (:meth:`SqlLog.append_columns <sensorimotor.store.log.SqlLog.append_columns>`) is
        given the rows, any other the new events."""
        streams = list(batch.by_stream())
        inner: Any = self.inner
        by_columns = getattr(inner, "append_columns", None)

        def store() -> Receipt:
            new = self.admit_columns(batch)
            named = self._expected(streams, None)
            if by_columns is not None:
                return by_columns(batch, new, expected=named)  # type: ignore[no-any-return]
            fresh = [batch[i] for i in np.flatnonzero(new).tolist()]
            return self.inner.append(fresh, expected=named)

        return self._append(store, streams, len(batch), None)

    def _append(
        self,
        store: Callable[[], Receipt],
        streams: list[Stream],
        n: int,
        expected: Mapping[Stream, int] | None,
    ) -> Receipt:
        """Check and store (``store`` admits the batch, then appends what is new, naming
        the positions it read) with the retries of :meth:`append`."""
        for attempt in range(TRIES):
            self._undo = {}
            try:
                receipt = store()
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
                n - receipt.stored,
                receipt.last_seq,
                receipt.positions,
                receipt.preceding,
            )
        raise AssertionError("unreachable")  # pragma: no cover

    def _expected(
        self, streams: list[Stream], expected: Mapping[Stream, int] | None
    ) -> dict[Stream, int]:
        """The positions an append names: those this log read of ``streams`` (loaded by
        the admit before), and the caller's own."""
        named = {stream: self.heads[stream] for stream in streams}
        if expected is not None:
            named.update(expected)
        return named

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


STRETCH_TYPES = frozenset({ObsEvent, ActionEvent, RewardEvent, ObjectEvent})
"""The kinds :func:`admit_columns` takes (those a replay folds as columns)."""
MIN_STRETCH = 16
"""Fewest events worth checking as columns (shorter stretches go one by one)."""

_OBS, _ACTION, _REWARD, _OBJECT = (
    int(Kind.OBS),
    int(Kind.ACTION),
    int(Kind.REWARD),
    int(Kind.OBJECT),
)


@dataclass(frozen=True, slots=True)
class Stretch:
    """Obs, action, reward and object events of one stream as columns."""

    kind: npt.NDArray[np.uint8]
    t: Ints
    value: Ints
    """obs ``s``, action ``a``, reward ``value``; for an object event its label's code."""
    named: Ints
    """The episode an action names (0: none)."""
    labels: Sequence[str | None]
    """The label of each code."""
    obs: Callable[[int], ObsEvent]
    """The observation at a place of the stretch."""


def admit_columns(position: Position, stretch: Stretch) -> bool:
    """Take obs, action, reward and object events of one stream at once, as columns: True
    where every one is new and follows (``position`` moves on past them as
    :meth:`~sct_model.fold.Position.admit` of each would move it); False, with nothing
    moved, where the stretch is not that regular (a duplicate, an event out of order or out
    of range, a mask, an episode named that is not the current one, a run that ended): then
    the caller takes the events one by one, which says what each one is.

    Regular means what a writer writes: observations and actions alternate, obs(t), a(t),
    obs(t+1), ..., an obs(0) (a new episode) after an action or an obs t >= 1; values in
    the run's range; every reward (t, value) and object mark (t, label) once per episode."""
    if position.ended or position.mask is not None:
        return False
    run = position.run
    kind, t, value = stretch.kind, stretch.t, stretch.value
    is_obs, is_act = kind == _OBS, kind == _ACTION
    if np.any(value[is_obs] >= run.n_sensors) or np.any(value[is_act] >= run.n_actions):
        return False
    # the episode of each event: one more after each obs(0)
    opens = is_obs & (t == 0)
    episode = position.episode + np.cumsum(opens)
    # steps: obs(t) a(t) obs(t+1) ...; an obs(0) after an action or an obs t >= 1
    steps = np.flatnonzero(is_obs | is_act)
    if len(steps):
        sk, st = kind[steps], t[steps]
        prev_kind = np.empty(len(steps), dtype=np.int64)
        prev_t = np.empty(len(steps), dtype=np.int64)
        prev_kind[1:], prev_t[1:] = sk[:-1], st[:-1]
        if position.decided:
            prev_kind[0], prev_t[0] = _ACTION, position.t
        elif position.t >= 0:
            prev_kind[0], prev_t[0] = _OBS, position.t
        else:  # no observation in this episode yet: only an obs(0) follows
            prev_kind[0], prev_t[0] = 0, -1
        obs_step = sk == _OBS
        after_act = prev_kind == _ACTION
        # (an obs(0) after a(0) or obs(0) may be that episode's obs(0) again: one by one)
        opening = (st == 0) & ((prev_t > 0) | (prev_kind == 0))
        ok_obs = obs_step & (opening | (after_act & (st == prev_t + 1)))
        ok_act = ~obs_step & (prev_kind == _OBS) & (st == prev_t)
        if not bool(np.all(ok_obs | ok_act)):
            return False
    if np.any(is_act):
        names = stretch.named[is_act]
        if np.any((names != 0) & (names != episode[is_act])):
            return False
    feedback = _marks(kind == _REWARD, episode, t, value, position.episode, position.feedback)
    if feedback is None:
        return False
    labels = stretch.labels
    codes = {label: code for code, label in enumerate(labels)}
    taken = {(m[1], codes[m[2]]) for m in position.marks if m[0] == "object" and m[2] in codes}
    placed = _marks(kind == _OBJECT, episode, t, value, position.episode, taken)
    if placed is None:
        return False
    new_marks: set[tuple[Any, ...]] = {("object", tt, labels[code]) for tt, code in placed}
    last_ep = int(episode[-1])
    # every event is new: move the position on as admit of each would
    obs_at = np.flatnonzero(is_obs)
    if last_ep != position.episode:  # the last episode began in this stretch
        position.episode = last_ep
        position.feedback = feedback
        position.marks = new_marks
        position.last_action = None
    else:
        position.feedback |= feedback
        position.marks |= new_marks
    acts_at = np.flatnonzero(is_act)
    if len(acts_at):
        a = int(acts_at[-1])
        if int(episode[a]) == last_ep:
            position.last_action = (int(t[a]), int(value[a]))
    if len(obs_at):
        j = int(obs_at[-1])
        last = stretch.obs(j)
        position.t = int(t[j])
        position.last_obs = last
        position.opening = last if position.t == 0 else None
        position.mask = None
    return True


class _Rows(Protocol):
    """A batch as the check reads it: events by place, and stretches as columns."""

    plain: npt.NDArray[np.bool_]
    """Rows of the kinds a stretch takes."""

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Event: ...

    def by_stream(self) -> dict[Stream, Ints]: ...

    def stretch(self, indexes: Ints) -> Stretch | None:
        """The rows ``indexes`` (all plain) as columns; None where they cannot be."""


class _EventRows:
    """A list of events as rows."""

    def __init__(self, events: Sequence[Event]) -> None:
        self.events = events
        self.plain = np.fromiter(
            (type(e) in STRETCH_TYPES for e in events), dtype=np.bool_, count=len(events)
        )

    def __len__(self) -> int:
        return len(self.events)

    def __getitem__(self, i: int) -> Event:
        return self.events[i]

    def by_stream(self) -> dict[Stream, Ints]:
        streams: dict[Stream, list[int]] = {}
        for index, event in enumerate(self.events):
            stream = (event.run, event.agent)
            found = streams.get(stream)
            if found is None:
                streams[stream] = [index]
            else:
                found.append(index)
        return {s: np.array(i, dtype=np.int64) for s, i in streams.items()}

    def stretch(self, indexes: Ints) -> Stretch | None:
        events = [self.events[i] for i in indexes.tolist()]
        n = len(events)
        kinds = bytearray(n)
        ts: list[int] = [0] * n
        values: list[int] = [0] * n
        named: list[int] = [0] * n  # the episode an action names (0: none)
        labels: dict[str | None, int] = {}
        for i, event in enumerate(events):
            cls = type(event)
            if cls is ObsEvent:
                if event.mask is not None:
                    return None
                kinds[i] = _OBS
                values[i] = event.s
            elif cls is ActionEvent:
                kinds[i] = _ACTION
                values[i] = event.a
                named[i] = event.episode or 0
            elif cls is RewardEvent:
                kinds[i] = _REWARD
                values[i] = event.value
            else:
                kinds[i] = _OBJECT
                label = event.label
                code = labels.get(label)
                if code is None:
                    code = labels[label] = len(labels)
                values[i] = code
            ts[i] = event.t
        return Stretch(
            kind=np.frombuffer(bytes(kinds), dtype=np.uint8),
            t=np.array(ts, dtype=np.int64),
            value=np.array(values, dtype=np.int64),
            named=np.array(named, dtype=np.int64),
            labels=list(labels),
            obs=lambda j: cast("ObsEvent", events[j]),
        )


class _ColumnRows:
    """An :class:`~sensorimotor.store.eventcolumns.EventColumns` as rows."""

    def __init__(self, batch: EventColumns) -> None:
        self.batch = batch
        self.plain = batch.plain.copy()  # and the obs (without a mask) and actions kept as
        for i, event in batch.events.items():  # events, whose columns are there too
            if type(event) is ActionEvent or (type(event) is ObsEvent and event.mask is None):
                self.plain[i] = True

    def __len__(self) -> int:
        return len(self.batch)

    def __getitem__(self, i: int) -> Event:
        return self.batch[i]

    def by_stream(self) -> dict[Stream, Ints]:
        return self.batch.by_stream()

    def stretch(self, indexes: Ints) -> Stretch | None:
        b = self.batch
        kind = b.kind[indexes]
        value = np.where(kind == _OBJECT, b.label[indexes], b.x[indexes])
        return Stretch(
            kind=kind,
            t=b.t[indexes],
            value=value,
            named=b.named[indexes],
            labels=b.labels,
            obs=lambda j: cast("ObsEvent", b[int(indexes[j])]),
        )


def _distinct(ep: Ints, tt: Ints, vv: Ints) -> bool:
    """Whether every (ep, t, value) is there once (at a glance where (ep, t) only grows, as
    a writer's feedback does)."""
    dep, dt = np.diff(ep), np.diff(tt)
    if bool(np.all((dep > 0) | ((dep == 0) & (dt > 0)))):
        return True
    keys = np.stack((ep, tt, vv), axis=1)
    return len(np.unique(keys, axis=0)) == len(keys)


def _marks(
    which: npt.NDArray[np.bool_],
    episode: npt.NDArray[np.int64],
    t: npt.NDArray[np.int64],
    value: npt.NDArray[np.int64],
    current: int,
    taken: set[tuple[int, int]],
) -> set[tuple[int, int]] | None:
    """The (t, value) of the events ``which`` in the last episode of the stretch, where
    every (episode, t, value) is there once and none of the current episode's is in
    ``taken``; None otherwise."""
    if not np.any(which):
        return set()
    ep, tt, vv = episode[which], t[which], value[which]
    if not _distinct(ep, tt, vv):
        return None
    here = ep == current
    if (
        taken
        and np.any(here)
        and not taken.isdisjoint(zip(tt[here].tolist(), vv[here].tolist(), strict=True))
    ):
        return None
    last = ep == episode[-1]
    return set(zip(tt[last].tolist(), vv[last].tolist(), strict=True))
