"""One event to the parts of a stored row and back, and the episode count of a stream.

An event becomes ``(kind, t, x, label, payload)``: the plain columns a replay reads, and the
rest of its fields as compact, canonical JSON (sorted keys, no spaces).  ``dig`` is a 64-bit
digest of that JSON, so that payloads take part in the idempotency key through one integer.

Which field goes to which column is fixed per schema version (``FIELDS``); a stored row is
turned back into a dict of its own version and upcast by :func:`sct_model.events.event_from_dict`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sct_model import events as ev
from sct_model.events import Kind
from sct_model.fold import next_episode
from sensorimotor.store.errors import BrokenEvent, LogError
from sensorimotor.store.schema import KIND_CODES, KIND_NAMES

FIELDS: dict[int, dict[str, tuple[str | None, str | None, str | None]]] = {
    1: {
        "run": (None, None, None),
        "obs": ("t", "s", "object"),
        "action": ("t", "a", "mode"),
        "reward": ("t", "value", None),
        "object": ("t", None, "label"),
        "phase": ("t", None, None),
        "end": (None, None, None),
    }
}
FIELDS[2] = FIELDS[1]  # version 2 added obs ``mask`` (payload) and action ``episode`` (ep)
"""Per stored schema version and kind: the fields held in the t, x and label columns."""


def column_versions() -> tuple[int, ...]:
    """Schema versions whose obs, action, reward and object rows fold from their plain
    columns as rows of the current version do, so that a replay reads them as columns: the
    current one, and each older one with the same columns whose upcast to the current one
    only adds optional fields (:data:`sct_model.events.ONLY_ADD_OPTIONAL`).  An action of
    version 1 differs from one of version 2 only in naming no episode, which a fold by
    columns never reads: the episode follows from the stream (its observations with t = 0),
    as the fold counts it.  A row of any other version is decoded and upcast one event at a
    time."""
    current = ev.SCHEMA_VERSION
    layout = FIELDS.get(current, FIELDS[max(FIELDS)])
    versions = [current]
    v = current - 1
    while v >= 1 and ev.UPCASTERS.get(v) in ev.ONLY_ADD_OPTIONAL and FIELDS.get(v) == layout:
        versions.append(v)
        v -= 1
    return tuple(sorted(versions))


_COMMON = ("kind", "run", "agent", "v")
OBS, ACTION, REWARD, RUN = Kind.OBS, Kind.ACTION, Kind.REWARD, Kind.RUN


@dataclass(frozen=True, slots=True)
class RowParts:
    """An event as stored: the plain columns and the JSON of the other fields."""

    kind: int
    v: int
    t: int
    x: int
    label: str | None
    payload: str | None
    dig: int


def to_json(data: Mapping[str, Any]) -> str:
    """Compact canonical JSON (sorted keys, no whitespace, no NaN)."""
    try:
        return json.dumps(data, separators=(",", ":"), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise LogError(f"event fields {sorted(data)} are not JSON-serializable: {exc}") from None


def digest(payload: str | None) -> int:
    """A signed 64-bit digest of ``payload``; 0 only for no payload."""
    if payload is None:
        return 0
    raw = hashlib.blake2b(payload.encode(), digest_size=8).digest()
    return int.from_bytes(raw, "big", signed=True) or 1


def encode(event: ev.Event) -> RowParts:
    """The stored parts of ``event`` (fast paths for the three step kinds)."""
    if isinstance(event, ev.ObsEvent):
        payload = None
        if event.raw is not None or event.mask is not None:
            extra: dict[str, Any] = {}
            if event.raw is not None:
                extra["raw"] = list(event.raw)
            if event.mask is not None:
                extra["mask"] = list(event.mask)
            payload = to_json(extra)
        return RowParts(OBS, event.v, event.t, event.s, event.object, payload, digest(payload))
    if isinstance(event, ev.ActionEvent):
        # the episode is the row's ep column; an action that names none is stored as what
        # it is, an action of schema version 1
        v = 1 if event.episode is None else event.v
        return RowParts(ACTION, v, event.t, event.a, event.mode, None, 0)
    if isinstance(event, ev.RewardEvent):
        return RowParts(REWARD, event.v, event.t, event.value, None, None, 0)
    data = ev.event_to_dict(event)
    kind = str(data["kind"])
    t_field, x_field, label_field = FIELDS[1][kind]
    t = int(data.pop(t_field)) if t_field else 0
    x = int(data.pop(x_field)) if x_field else 0
    label = data.pop(label_field) if label_field else None
    for name in _COMMON:
        data.pop(name, None)
    payload = to_json(data) if data else None
    return RowParts(KIND_CODES[kind], event.v, t, x, label, payload, digest(payload))


def decode(
    *,
    seq: int,
    kind: int,
    v: int,
    t: int,
    x: int,
    label: str | None,
    payload: str | None,
    run: str,
    agent: str,
    ep: int | None = None,
) -> ev.Event:
    """The event of a stored row, upcast to the current schema version.  ``ep`` (the row's
    episode column) is the ``episode`` of an action of schema version 2 and later.

    Raises :class:`LogError` naming ``seq`` for a row of a newer schema version or one that
    does not make a valid event."""
    name = KIND_NAMES.get(kind)
    if name is None:
        raise BrokenEvent(f"event seq {seq}: unknown kind code {kind}")
    current = ev.SCHEMA_VERSION
    if v > current:
        raise LogError(
            f"event seq {seq} has schema version {v}, newer than this sct understands "
            f"({current}); upgrade sct to read this log"
        )
    layout = FIELDS.get(v, FIELDS[max(FIELDS)])
    t_field, x_field, label_field = layout[name]
    data: dict[str, Any] = {"kind": name, "run": run, "agent": agent, "v": v}
    if payload is not None:
        try:
            fields = json.loads(payload)
        except ValueError as exc:
            raise BrokenEvent(f"event seq {seq}: payload is not JSON ({exc})") from None
        if not isinstance(fields, dict) or set(fields) & set(data):
            raise BrokenEvent(f"event seq {seq}: payload is not an object of the event's fields")
        data.update(fields)
    if t_field:
        data[t_field] = t
    if x_field:
        data[x_field] = x
    if label_field and (label is not None or name == "object"):
        data[label_field] = label
    if name == "action" and v >= 2 and ep:
        data["episode"] = ep
    try:
        return ev.event_from_dict(data)
    except (ev.EventError, TypeError, ValueError) as exc:
        raise BrokenEvent(f"event seq {seq}: {exc}") from None


Opening = tuple[Any, ...]
"""What identifies an ``obs`` with ``t`` = 0 among others: its stored columns (x, label, dig)."""


class EpisodeCounter:
    """The episode number of each event of one stream (part of the idempotency key), counted
    by the fold's rule (:func:`sct_model.fold.next_episode`), an observation being told from
    another by its stored columns (x, label, dig).

    A ``run`` event is episode 0 and starts the count afresh: the events after it are
    numbered as from the stream's start, so a batch (an import) that holds a stream from its
    run event onwards gets the same numbers as when it was first stored.  Events between a
    stream's run event and its first ``obs t=0`` are in episode 0."""

    __slots__ = ("ep", "opening")

    def __init__(self, ep: int = 0, opening: Opening | None = None) -> None:
        self.ep = ep
        self.opening = opening
        """The columns of the current episode's obs(0) while it has no obs t >= 1, else None."""

    def copy(self) -> EpisodeCounter:
        return EpisodeCounter(self.ep, self.opening)

    def place(self, kind: int, t: int, opening: Opening | None = None) -> int:
        """The episode of the next event of the stream (kind code, t; for an obs its
        columns ``opening``)."""
        self.ep, self.opening = next_episode(self.ep, self.opening, kind, t, opening)
        return self.ep

    def note_stored(self, ep: int, kind: int, t: int, opening: Opening | None = None) -> None:
        """Track the stored state instead: (latest episode, its opening obs(0) if no obs
        t >= 1 yet)."""
        if ep > self.ep:
            self.ep = ep
            self.opening = opening if kind == OBS and t == 0 else None
        elif ep == self.ep and kind == OBS and t >= 1:
            self.opening = None
