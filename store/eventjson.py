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
from collections.abc import Callable, Mapping
from typing import Any

import msgspec

from sct_model.events import EVENT_TYPES, Event, event_to_dict

__all__ = ["encode_event"]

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
