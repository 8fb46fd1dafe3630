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
from sensorimotor.store.errors import LogError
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
"""Per stored schema version and kind: the fields held in the t, x and label columns."""

_COMMON = ("kind", "run", "agent", "v")
OBS, ACTION, REWARD = KIND_CODES["obs"], KIND_CODES["action"], KIND_CODES["reward"]
RUN = KIND_CODES["run"]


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
        payload = None if event.raw is None else to_json({"raw": list(event.raw)})
        return RowParts(OBS, event.v, event.t, event.s, event.object, payload, digest(payload))
    if isinstance(event, ev.ActionEvent):
        return RowParts(ACTION, event.v, event.t, event.a, event.mode, None, 0)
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
) -> ev.Event:
    """The event of a stored row, upcast to the current schema version.

    Raises :class:`LogError` naming ``seq`` for a row of a newer schema version or one that
    does not make a valid event."""
    name = KIND_NAMES.get(kind)
    if name is None:
        raise LogError(f"event seq {seq}: unknown kind code {kind}")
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
            data.update(json.loads(payload))
        except ValueError as exc:
            raise LogError(f"event seq {seq}: payload is not JSON ({exc})") from None
    if t_field:
        data[t_field] = t
    if x_field:
        data[x_field] = x
    if label_field and (label is not None or name == "object"):
        data[label_field] = label
    try:
        return ev.event_from_dict(data)
    except ev.EventError as exc:
        raise LogError(f"event seq {seq}: {exc}") from None


class EpisodeCounter:
    """The episode number of each event of one stream (part of the idempotency key).

    An ``obs`` with ``t`` = 0 starts a new episode once the current one has an obs with
    ``t`` >= 1; before that it is the same episode (so a retried ``obs t=0`` is a duplicate,
    not a new episode).  A ``run`` event is episode 0 and starts the count afresh: the events
    after it are numbered as from the stream's start, so a batch (an import) that holds a
    stream from its run event onwards gets the same numbers as when it was first stored.
    Events between a stream's run event and its first ``obs t=0`` are in episode 0."""

    __slots__ = ("ep", "progressed")

    def __init__(self, ep: int = 0, progressed: bool = True) -> None:
        self.ep = ep
        self.progressed = progressed

    def copy(self) -> EpisodeCounter:
        return EpisodeCounter(self.ep, self.progressed)

    def place(self, kind: int, t: int) -> int:
        """The episode of the next event of the stream (kind code, t)."""
        if kind == OBS:
            if t == 0:
                if self.progressed:
                    self.ep += 1
                    self.progressed = False
            else:
                self.progressed = True
        elif kind == RUN:
            self.ep = 0
            self.progressed = True
        return self.ep

    def note_stored(self, ep: int, kind: int, t: int) -> None:
        """Track the stored state instead: (latest episode, whether it has an obs t >= 1)."""
        if ep > self.ep:
            self.ep = ep
            self.progressed = kind == OBS and t >= 1
        elif ep == self.ep and kind == OBS and t >= 1:
            self.progressed = True
