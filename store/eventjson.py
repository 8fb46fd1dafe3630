"""Events as compact JSON, fast: the bytes of one JSON Lines line or one MCAP event message.

The same object as ``event_to_dict`` (the contract's field names, in its order, optional
fields that are None left out), led by the event's place in the log where given (``seq``,
``at_ms``), encoded by one reused ``msgspec`` encoder.  Per event type the field names and
which of them may be left out are worked out once; an event is read with one
``operator.attrgetter`` call.  Text is UTF-8 (a label's non-ASCII letters are written as they
are, not as ``\\u`` escapes); a non-finite float, which no event holds, is refused.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import msgspec

from sct_model.events import EVENT_TYPES, SCHEMA_VERSION, Event, Kind, event_to_dict
from sensorimotor.store.recorder import stored_from_row

__all__ = ["RowLines", "encode_event"]

_OPTIONAL_NONE = frozenset({"object", "raw", "phase", "strategy", "mask", "episode"})
"""Fields an export leaves out where they are None (as ``event_to_dict`` does)."""
_ENCODER = msgspec.json.Encoder()

Plan = tuple[str, tuple[str, ...], Callable[[Event], tuple[Any, ...]], frozenset[int]]


def _plan(cls: type[Event]) -> Plan:
    names = tuple(f.name for f in dataclasses.fields(cls))
    optional = frozenset(i for i, name in enumerate(names) if name in _OPTIONAL_NONE)
    getter = operator.attrgetter(*names)
    return cls.kind, names, getter, optional


_PLANS: dict[type[Event], Plan] = {cls: _plan(cls) for cls in EVENT_TYPES.values()}
_PLAIN = frozenset(cls for cls in EVENT_TYPES.values() if cls.kind in ("obs", "action", "reward"))
"""Types whose fields are ints, strings and tuples of numbers or booleans only."""


def encode_event(event: Event, seq: int | None = None, at_ms: int | None = None) -> bytes:
    """``{"seq", "at_ms", **event_to_dict(event)}`` (each position field where given) as
    compact JSON bytes."""
    cls = type(event)
    if cls not in _PLAIN:
        data: dict[str, Any] = {}
        if seq is not None:
            data["seq"] = seq
        if at_ms is not None:
            data["at_ms"] = at_ms
        data.update(event_to_dict(event))
        _check_finite(data)
        return _ENCODER.encode(data)
    kind, names, getter, optional = _PLANS[cls]
    out: dict[str, Any] = {}
    if seq is not None:
        out["seq"] = seq
    if at_ms is not None:
        out["at_ms"] = at_ms
    out["kind"] = kind
    for i, value in enumerate(getter(event)):
        if value is None and i in optional:
            continue
        out[names[i]] = value
    return _ENCODER.encode(out)  # an obs's raw numbers are finite by construction


def _check_finite(value: object) -> None:
    """Refuse NaN and infinities (as ``json.dumps(..., allow_nan=False)`` did)."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"out of range float value {value!r}: JSON has no NaN or infinity")
    elif isinstance(value, Mapping):
        for item in value.values():
            _check_finite(item)
    elif isinstance(value, list | tuple):
        for item in value:
            _check_finite(item)


class RowLines:
    """JSON Lines lines straight from stored rows (``seq, stream, kind, v, t, x, label,
    payload, ep, at``), the bytes :func:`encode_event` writes for the event each row makes.

    An obs, action or reward row without a payload, and an obs row whose payload (its raw
    values or mask) an earlier row had, is written from its columns.  The first row of each
    shape (kind, version, stream, label, an obs's payload) is also made an event, which checks
    its run, agent and label and that the bytes from the columns are the event's own (where
    they are not, every row of that shape is made an event); a later row of the shape is
    written from its columns where its numbers are ones the event takes (t >= 0, s and a >=
    0, a reward of +1 or -1, an episode >= 0).  Every other row is made an event, so a row
    no event can be made of raises as :func:`~sensorimotor.store.logslice.read_slice` does."""

    def __init__(self) -> None:
        self._shapes: dict[tuple[int, int, int, int, str | None], Callable[..., bytes] | None] = {}

    def lines(
        self,
        rows: Iterable[Sequence[Any]],
        streams: Mapping[int, tuple[str, str]],
        labels: Mapping[int, str],
    ) -> list[bytes]:
        shapes = self._shapes
        out: list[bytes] = []
        for row in rows:
            seq, sid, kind, v, t, x, lid, payload, ep, at = row
            write = None
            if (payload is None or kind == _OBS) and t >= 0:
                shape = (kind, v, sid, lid or 0, payload)
                write = shapes.get(shape, _UNSEEN)
                if write is _UNSEEN:
                    if payload is not None and len(shapes) >= MOST_SHAPES:
                        out.append(_event_line(row, streams, labels))
                        continue
                    write = shapes[shape] = self._learn(row, streams, labels)
                    out.append(_event_line(row, streams, labels))
                    continue
                if write is not None and (
                    (x not in (1, -1)) if kind == _REWARD else (x < 0 or ep < 0)
                ):
                    write = None
            if write is None:
                out.append(_event_line(row, streams, labels))
            else:
                out.append(write(seq, at, t, x, ep))
        return out

    @staticmethod
    def _learn(
        row: Sequence[Any], streams: Mapping[int, tuple[str, str]], labels: Mapping[int, str]
    ) -> Callable[..., bytes] | None:
        """How rows of ``row``'s shape are written from their columns (None: as events),
        checked against ``row``'s own event (which raises where it cannot be made)."""
        seq, sid, kind, v, t, x, lid, _payload, ep, at = row
        want = _event_line(row, streams, labels)
        if kind not in (_OBS, _ACTION, _REWARD) or v > SCHEMA_VERSION:
            return None
        run, agent = streams[int(sid)]
        label = labels[int(lid)] if lid else None
        head = '"kind":"' + EVENT_KIND_NAMES[kind] + '","run":' + _ENCODER.encode(run).decode()
        head += ',"agent":' + _ENCODER.encode(agent).decode() + f',"v":{SCHEMA_VERSION},"t":'
        write: Callable[..., bytes]
        if kind == _OBS:
            # what follows s: the object, and the raw values and mask of the payload, as the
            # event writes them (the same for every row of the shape)
            start = f'{{"seq":{seq},"at_ms":{at},{head}{t},"s":{x}'.encode()
            if not want.startswith(start):
                return None
            tail = want[len(start) :].decode()

            def write(seq: int, at: int, t: int, x: int, _ep: int) -> bytes:
                return f'{{"seq":{seq},"at_ms":{at},{head}{t},"s":{x}{tail}'.encode()

        elif kind == _ACTION:
            mode = ',"mode":' + _ENCODER.encode("explore" if label is None else label).decode()
            if v < 2:  # no episode: schema version 1

                def write(seq: int, at: int, t: int, x: int, _ep: int) -> bytes:
                    return f'{{"seq":{seq},"at_ms":{at},{head}{t},"a":{x}{mode}}}'.encode()

            else:

                def write(seq: int, at: int, t: int, x: int, ep: int) -> bytes:
                    end = f',"episode":{ep}}}' if ep else "}"
                    return f'{{"seq":{seq},"at_ms":{at},{head}{t},"a":{x}{mode}{end}'.encode()

        else:

            def write(seq: int, at: int, t: int, x: int, _ep: int) -> bytes:
                return f'{{"seq":{seq},"at_ms":{at},{head}{t},"value":{x}}}'.encode()

        if write(int(seq), int(at), int(t), int(x), int(ep)) != want:
            return None
        return write


_UNSEEN: Any = object()
MOST_SHAPES = 4096
"""Shapes learnt at most: observations with payloads (raw values, a mask) each make a shape
of their own, and those with raw values seldom repeat."""
_OBS, _ACTION, _REWARD = int(Kind.OBS), int(Kind.ACTION), int(Kind.REWARD)
EVENT_KIND_NAMES = {int(kind): kind.label for kind in Kind}


def _event_line(
    row: Sequence[Any], streams: Mapping[int, tuple[str, str]], labels: Mapping[int, str]
) -> bytes:
    stored = stored_from_row(row[:9], streams, labels)
    return encode_event(stored.event, stored.seq, int(row[9]))
