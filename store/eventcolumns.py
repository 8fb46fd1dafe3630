"""The events of a JSON Lines file as columns: what an import checks and stores.

A line of an obs, action, reward or object event of the current schema version without a
payload (no ``raw``, no ``mask``: the lines a writer writes) is decoded by msgspec into a typed
record and goes straight into columns (kind, stream, t, x, label, the episode an action names);
its values are checked with the events' own rules (:mod:`sct_model.events`: the same limits,
and the same id and text checks, once per distinct value) and the log's 64-bit range.  Every
other line, and every line the typed records or these checks refuse, is read by the caller's
reader one at a time, as an event (which names the fault of a bad line); a row is made an
event only where it is asked for (:meth:`EventColumns.__getitem__`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import msgspec
import numpy as np
import numpy.typing as npt

from sct_model.events import (
    MINIMUMS,
    REWARD_VALUES,
    SCHEMA_VERSION,
    ActionEvent,
    Event,
    EventError,
    Kind,
    ObjectEvent,
    ObsEvent,
    RewardEvent,
    check_id,
    check_label,
)

Stream = tuple[str, str]
Ints = npt.NDArray[np.int64]
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
"""The integers the log stores."""
Int64 = Annotated[int, msgspec.Meta(ge=INT64_MIN, le=INT64_MAX)]
"""An integer of a plain line: one out of the 64-bit range makes the line not plain (its
reader names it)."""

_OBS, _ACTION, _REWARD, _OBJECT = (
    int(k) for k in (Kind.OBS, Kind.ACTION, Kind.REWARD, Kind.OBJECT)
)


@dataclass(frozen=True, slots=True)
class EventColumns:
    """A batch of events, those of the ``plain`` rows as columns, the others as events."""

    kind: npt.NDArray[np.uint8]
    """The :class:`~sct_model.events.Kind` of each event."""
    stream: npt.NDArray[np.int32]
    """Each event's stream, an index into :attr:`streams`."""
    t: Ints
    """``t`` of a plain row, and of an obs or action kept as an event."""
    x: Ints
    """obs ``s``, action ``a``, reward ``value``; 0 for an object event (as ``t``)."""
    label: npt.NDArray[np.int32]
    """obs ``object``, action ``mode``, object ``label``: an index into :attr:`labels`."""
    named: Ints
    """The episode an action names (0: none; as ``t``)."""
    plain: npt.NDArray[np.bool_]
    """Whether the row is in the columns (else its event is in :attr:`events`)."""
    events: dict[int, Event]
    streams: list[Stream]
    """(run, agent) of the streams (some may have no row)."""
    labels: list[str | None]
    """Label texts; ``labels[0]`` is None (no label)."""
    lines: Ints
    """The line of the file each event was read from."""

    def __len__(self) -> int:
        return len(self.kind)

    def __getitem__(self, i: int) -> Event:
        """The event of row ``i``."""
        i = int(i)
        found = self.events.get(i)
        if found is not None:
            return found
        run, agent = self.streams[int(self.stream[i])]
        kind, t, x = int(self.kind[i]), int(self.t[i]), int(self.x[i])
        label = self.labels[int(self.label[i])]
        if kind == _OBS:
            return ObsEvent(run=run, agent=agent, t=t, s=x, object=label)
        if kind == _ACTION:
            named = int(self.named[i]) or None
            return ActionEvent(run=run, agent=agent, t=t, a=x, mode=str(label), episode=named)
        if kind == _REWARD:
            return RewardEvent(run=run, agent=agent, t=t, value=x)
        return ObjectEvent(run=run, agent=agent, t=t, label=label)

    def to_list(self) -> list[Event]:
        """Every event, in order."""
        return [self[i] for i in range(len(self))]

    def by_stream(self) -> dict[Stream, Ints]:
        """The rows of each stream, in order (streams in the order they first appear)."""
        return {self.streams[s]: rows for s, rows in groups(self.stream, len(self.streams)).items()}

    @classmethod
    def of_events(cls, numbered: Sequence[tuple[int, Event]]) -> EventColumns:
        """A batch of (line, event) pairs with no row in columns."""
        n = len(numbered)
        keys: dict[Stream, int] = {}
        stream = [keys.setdefault((e.run, e.agent), len(keys)) for _line, e in numbered]
        zeros = np.zeros(n, dtype=np.int64)
        return cls(
            kind=np.array([int(Kind.named(e.kind)) for _l, e in numbered], dtype=np.uint8),
            stream=np.array(stream, dtype=np.int32),
            t=zeros,
            x=zeros,
            label=np.zeros(n, dtype=np.int32),
            named=zeros,
            plain=np.zeros(n, dtype=np.bool_),
            events={i: e for i, (_line, e) in enumerate(numbered)},
            streams=list(keys),
            labels=[None],
            lines=np.array([line for line, _e in numbered], dtype=np.int64),
        )


_FEW = 8
"""Up to this many distinct values :func:`groups` finds each one's places by a look at all."""


def first_seen(values: npt.NDArray[np.integer[Any]], size: int) -> list[int]:
    """The distinct ``values`` (each in 0..size-1) in the order they first appear."""
    n = len(values)
    first = np.full(size, n, dtype=np.int64)
    np.minimum.at(first, values, np.arange(n, dtype=np.int64))
    present = np.flatnonzero(first < n)
    return [int(v) for v in present[np.argsort(first[present])]]


def groups(values: npt.NDArray[np.integer[Any]], size: int) -> dict[int, Ints]:
    """The places of each distinct value of ``values`` (each in 0..size-1), in order; the
    values in the order they first appear."""
    present = first_seen(values, size)
    if len(present) <= _FEW:
        return {v: np.flatnonzero(values == v) for v in present}
    order = np.argsort(values, kind="stable")
    ids, first, counts = np.unique(values[order], return_index=True, return_counts=True)
    parts = {int(v): order[f : f + c] for v, f, c in zip(ids, first, counts, strict=True)}
    return {v: parts[v] for v in present}


class _Plain(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, tag_field="kind"):
    """The fields every plain line has (and an export's position fields, ignored)."""

    run: str
    agent: str
    t: Int64
    v: Int64 = SCHEMA_VERSION
    seq: Int64 | None = None
    at_ms: Int64 | None = None


class _ObsLine(_Plain, tag="obs"):
    code: ClassVar[int] = _OBS
    episode: ClassVar[None] = None
    x: Int64 = msgspec.field(name="s")
    label: str | None = msgspec.field(default=None, name="object")


class _ActionLine(_Plain, tag="action"):
    code: ClassVar[int] = _ACTION
    x: Int64 = msgspec.field(name="a")
    label: str = msgspec.field(default="explore", name="mode")
    episode: Int64 | None = None


class _RewardLine(_Plain, tag="reward"):
    code: ClassVar[int] = _REWARD
    episode: ClassVar[None] = None
    label: ClassVar[None] = None
    x: Int64 = msgspec.field(name="value")


class _ObjectLine(_Plain, tag="object"):
    code: ClassVar[int] = _OBJECT
    episode: ClassVar[None] = None
    x: ClassVar[int] = 0
    label: str | None


class _OtherLine(msgspec.Struct, tag_field="kind"):
    """A line that is not plain (a run, phase or end event): read as an event."""

    code: ClassVar[int] = 0
    run: ClassVar[None] = None
    agent: ClassVar[None] = None
    t: ClassVar[int] = 0
    v: ClassVar[int] = 0
    x: ClassVar[int] = 0
    label: ClassVar[None] = None
    episode: ClassVar[None] = None


class _RunLine(_OtherLine, tag="run"):
    pass


class _PhaseLine(_OtherLine, tag="phase"):
    pass


class _EndLine(_OtherLine, tag="end"):
    pass


_OTHER = _OtherLine()
"""What stands for a line the typed records refuse."""
_DECODE = msgspec.json.Decoder(
    _ObsLine | _ActionLine | _RewardLine | _ObjectLine | _RunLine | _PhaseLine | _EndLine
).decode

EventOfLine = Callable[[int], Event | None]
"""The event of line ``i`` (from 0) read one at a time (None: a blank line); raises the
error that names a bad line."""


def parse_columns(lines: Sequence[bytes], event_of: EventOfLine) -> EventColumns:
    """The events of ``lines`` (one JSON value each), plain lines as columns (module
    docstring), every other line by ``event_of``, in order: the first bad line raises."""
    decode = _DECODE
    rows: list[object] = []
    add = rows.append
    for line in lines:
        try:
            add(decode(line))
        except msgspec.DecodeError:  # a ValidationError too
            add(_OTHER)
    n = len(rows)
    code = np.fromiter((r.code for r in rows), np.uint8, n)  # type: ignore[attr-defined]
    v = np.fromiter((r.v for r in rows), np.int64, n)  # type: ignore[attr-defined]
    t = np.fromiter((r.t for r in rows), np.int64, n)  # type: ignore[attr-defined]
    x = np.fromiter((r.x for r in rows), np.int64, n)  # type: ignore[attr-defined]
    episodes = [r.episode for r in rows]  # type: ignore[attr-defined]
    given = np.fromiter((e is not None for e in episodes), np.bool_, n)
    named = np.fromiter((e or 0 for e in episodes), np.int64, n)
    label_ids: dict[str | None, int] = {None: 0}
    label = np.fromiter(
        (label_ids.setdefault(r.label, len(label_ids)) for r in rows),  # type: ignore[attr-defined]
        np.int32,
        n,
    )
    stream_ids: dict[Stream, int] = {}
    stream = np.fromiter(
        (stream_ids.setdefault((r.run, r.agent), len(stream_ids)) for r in rows),  # type: ignore[attr-defined]
        np.int32,
        n,
    )
    ok = (code != 0) & (v == SCHEMA_VERSION) & (t >= MINIMUMS["t"])
    is_obs, is_act = code == _OBS, code == _ACTION
    ok &= ~is_obs | (x >= MINIMUMS["s"])
    ok &= ~is_act | ((x >= MINIMUMS["a"]) & (~given | (named >= MINIMUMS["episode"])))
    ok &= (code != _REWARD) | np.isin(x, REWARD_VALUES)
    ok &= _valid(stream_ids, _valid_stream)[stream]
    ok &= _valid(label_ids, _valid_label)[label]
    events: dict[int, Event] = {}
    for i in np.flatnonzero(~ok).tolist():
        event = event_of(i)
        if event is not None:
            events[i] = event
            stream[i] = stream_ids.setdefault((event.run, event.agent), len(stream_ids))
            code[i] = int(Kind.named(event.kind))
            if isinstance(event, ObsEvent):  # (with raw values, say: the check reads its
                t[i], x[i], named[i] = event.t, event.s, 0  # columns all the same)
            elif isinstance(event, ActionEvent):
                t[i], x[i], named[i] = event.t, event.a, event.episode or 0
    keep = ok.copy()
    read = np.array(sorted(events), dtype=np.int64)
    keep[read] = True
    at = np.flatnonzero(keep)
    moved = np.searchsorted(at, read).tolist()  # where each event's row is after the drop
    return EventColumns(
        kind=code[at],
        stream=stream[at],
        t=t[at],
        x=x[at],
        label=label[at],
        named=named[at],
        plain=ok[at],
        events={j: events[i] for j, i in zip(moved, read.tolist(), strict=True)},
        streams=list(stream_ids),
        labels=list(label_ids),
        lines=at + 1,
    )


def _valid(ids: Mapping[Any, int], test: Callable[[Any], bool]) -> npt.NDArray[np.bool_]:
    """Per id of ``ids`` (values 0..n-1), whether its key passes ``test``."""
    out = np.zeros(len(ids), dtype=np.bool_)
    for key, i in ids.items():
        out[i] = test(key)
    return out


def _valid_stream(key: tuple[str | None, str | None]) -> bool:
    run, agent = key
    if run is None:
        return False
    try:
        check_id("obs", "run", run)
        check_id("obs", "agent", agent)
    except EventError:
        return False
    return True


def _valid_label(label: str | None) -> bool:
    try:
        check_label("obs", "object", label)
    except EventError:
        return False
    return True
