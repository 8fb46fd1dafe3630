"""MCAP export: a log as a file that Foxglove, the ``mcap`` tools and any MCAP reader open.

One channel per event kind, ``/sct/events/<kind>`` (JSON messages with a JSON schema: the
event's contract fields, led by ``seq`` and ``at_ms``), and derived channels that the fold of
the log computes, so that belief and learning can be plotted over time:

* ``/sct/<agent>/belief/h<h>/<object>``: ``{"run", "t", "seq", "object", "value"}``, the
  belief in ``object`` at history length ``h`` after each observation (the fold's belief,
  normalised across the objects the agent has met; nothing before it has met one). In a
  topic, spaces and slashes of an agent or object name become ``_`` (``small_can``);
* ``/sct/<agent>/smcs/h<h>``: ``{"run", "t", "seq", "value"}``, the number of distinct SMCs
  observed at history length ``h``, after every 100th observation (``smcs_every``: counting
  them walks the count tables, and they change slowly).

In Foxglove: open the file, add a Plot panel and plot e.g.
``/sct/pusher/belief/h3/can.value`` and ``/sct/pusher/belief/h3/box.value``.

Every message's log time (and publish time) is its event's wall-clock commit time (the log's
``at``, in nanoseconds); its MCAP ``sequence`` is the event's ``seq`` (mod 2**32). Derived
messages carry the time of the observation they follow. Derived channels need every event of
the streams taken, so a slice cut by kind, seq or time still folds the whole of its streams and
writes derived messages only for the observations inside the slice.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import msgspec
from mcap.writer import Writer

from sct_model.events import EVENT_TYPES, Event, ObsEvent, event_to_dict
from sct_model.fold import Fold, FoldError
from sensorimotor.store.errors import LogError
from sensorimotor.store.logslice import LogSlice, TimedEvent

__all__ = [
    "DERIVED_SCHEMA",
    "McapReport",
    "event_schema",
    "event_topic",
    "topic_part",
    "write_mcap",
]

PROFILE = "sct"
LIBRARY = "sensorimotor (sct) mcap export"

DERIVED_SCHEMA: dict[str, Any] = {
    "title": "sct derived value",
    "description": "A value the fold of the log computes after an observation.",
    "type": "object",
    "properties": {
        "run": {"type": "string"},
        "t": {"type": "integer", "description": "t of the observation s(t)"},
        "seq": {"type": "integer", "description": "seq of the observation in the log"},
        "object": {"type": "string", "description": "the object (belief channels only)"},
        "value": {"type": "number"},
    },
    "required": ["run", "t", "seq", "value"],
}


def topic_part(name: str) -> str:
    """``name`` as one part of a topic: spaces and slashes become ``_`` ("small can" is
    ``small_can``), so that Foxglove's message paths need no quoting."""
    return "".join("_" if c.isspace() or c == "/" else c for c in name)


def event_topic(kind: str) -> str:
    """The channel of events of ``kind``."""
    return f"/sct/events/{kind}"


@functools.cache
def event_schema(kind: str) -> dict[str, Any]:
    """The JSON schema of an exported event of ``kind`` (contract fields, seq, at_ms)."""
    cls = EVENT_TYPES[kind]
    generated = msgspec.json.schema(cls)
    body = dict(generated["$defs"][cls.__name__])  # one flat object: no $ref for readers
    properties = {
        "seq": {"type": "integer", "description": "position in the log (fold order)"},
        "at_ms": {"type": "integer", "description": "wall-clock commit time, unix ms"},
        "kind": {"type": "string", "const": kind},
        **body["properties"],
    }
    body["title"] = f"sct {kind} event"
    body["properties"] = properties
    body["required"] = ["seq", "at_ms", "kind", *body.get("required", [])]
    return body


@dataclass
class McapReport:
    """What an export wrote."""

    events: int = 0
    derived: int = 0
    channels: dict[str, int] = field(default_factory=dict)
    """Messages per topic."""


class _Channels:
    """Schemas and channels registered on first use."""

    def __init__(self, writer: Writer, report: McapReport) -> None:
        self.writer = writer
        self.report = report
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def _schema(self, name: str, schema: Mapping[str, Any]) -> int:
        if name not in self._schemas:
            self._schemas[name] = self.writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
        return self._schemas[name]

    def write(
        self,
        topic: str,
        schema_name: str,
        schema: Mapping[str, Any],
        data: Mapping[str, Any],
        at_ms: int,
        seq: int,
    ) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schema(schema_name, schema)
            )
            self._channels[topic] = channel
        ns = at_ms * 1_000_000
        self.writer.add_message(
            channel_id=channel,
            log_time=ns,
            publish_time=ns,
            sequence=seq % (1 << 32),
            data=json.dumps(data, separators=(",", ":"), allow_nan=False).encode(),
        )
        self.report.channels[topic] = self.report.channels.get(topic, 0) + 1


def write_mcap(
    events: Iterable[TimedEvent],
    out: BinaryIO,
    *,
    part: LogSlice | None = None,
    derived: bool = True,
    derive_every: int = 1,
    smcs_every: int = 100,
    metadata: Mapping[str, str] | None = None,
) -> McapReport:
    """Write ``events`` (seq order) as MCAP to ``out`` (module docstring).

    ``events`` must hold every event of the streams in ``part`` when ``derived`` is on (the
    fold needs them all); only those ``part`` keeps are written to the event channels.
    ``derive_every``: belief after every n-th observation of an agent (1: all);
    ``smcs_every``: SMC counts after every n-th one.
    """
    for name, every in (("derive_every", derive_every), ("smcs_every", smcs_every)):
        if every < 1:
            raise LogError(f"{name} {every}; allowed: an integer >= 1")
    part = part if part is not None else LogSlice()
    report = McapReport()
    writer = Writer(out)
    writer.start(profile=PROFILE, library=LIBRARY)
    channels = _Channels(writer, report)
    fold = Fold() if derived else None
    seen: dict[tuple[str, str], int] = {}
    for item in events:
        event = item.event
        if fold is not None:
            _apply(fold, item)
        if not part.keeps(item):
            continue
        data = {"seq": item.seq, "at_ms": item.at_ms, **event_to_dict(event)}
        channels.write(
            event_topic(event.kind),
            f"sct.{event.kind}",
            event_schema(event.kind),
            data,
            item.at_ms,
            item.seq,
        )
        report.events += 1
        if fold is not None and isinstance(event, ObsEvent):
            key = (event.run, event.agent)
            seen[key] = seen.get(key, 0) + 1
            n = seen[key] - 1
            belief, smcs = n % derive_every == 0, n % smcs_every == 0
            if belief or smcs:
                report.derived += _derive(fold, channels, item, event, belief, smcs)
    if metadata:
        writer.add_metadata(name="sct", data=dict(metadata))
    writer.finish()  # type: ignore[no-untyped-call]
    return report


def _apply(fold: Fold, item: TimedEvent) -> None:
    try:
        fold.apply(item.event)
    except FoldError as exc:
        raise LogError(
            f"seq {item.seq}: the fold refuses this event ({exc}); export without derived "
            "channels (--no-derived) or with the whole of its streams"
        ) from None


def _derive(
    fold: Fold, channels: _Channels, item: TimedEvent, event: Event, belief: bool, smcs: bool
) -> int:
    model = fold.state(event.run, event.agent).model
    t = getattr(event, "t", 0)
    n = 0
    base = {"run": event.run, "t": t, "seq": item.seq}
    for h in model.histories:
        for label, value in (model.belief_values(h) if belief else {}).items():
            topic = f"/sct/{topic_part(event.agent)}/belief/h{h}/{topic_part(label)}"
            data = {**base, "object": label, "value": value}
            channels.write(topic, "sct.derived", DERIVED_SCHEMA, data, item.at_ms, item.seq)
            n += 1
        if not smcs:
            continue
        topic = f"/sct/{topic_part(event.agent)}/smcs/h{h}"
        value = model.n_smcs(h)
        channels.write(
            topic, "sct.derived", DERIVED_SCHEMA, {**base, "value": value}, item.at_ms, item.seq
        )
        n += 1
    return n
