"""The export as it was before the chunked writer (commit 43edb78), kept as the bench's
baseline so that ``bench/bench_export.py`` times both in the same run: ``mcap``'s
:class:`~mcap.writer.Writer` with one ``add_message`` per message and ``json.dumps`` of
``event_to_dict`` per event.  Not used by sct itself."""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any, BinaryIO, TextIO

from mcap.writer import Writer

from sct_model.events import Event, ObsEvent, event_to_dict
from sct_model.fold import Fold
from sensorimotor.store.logslice import TimedEvent
from sensorimotor.store.mcap import DERIVED_SCHEMA, event_schema, event_topic, topic_part


class _Channels:
    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0

    def write(
        self, topic: str, schema_name: str, schema: Any, data: Any, at_ms: int, seq: int
    ) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self.writer.register_schema(
                    name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            channel = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[schema_name]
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
        self.messages += 1


def write_mcap_before(events: Iterable[TimedEvent], out: BinaryIO, derived: bool = True) -> int:
    """The old ``write_mcap`` of a whole log (derive_every 1, smcs_every 100); messages."""
    writer = Writer(out)
    writer.start(profile="sct", library="baseline")
    channels = _Channels(writer)
    fold = Fold() if derived else None
    seen: dict[tuple[str, str], int] = {}
    for item in events:
        event = item.event
        if fold is not None:
            fold.apply(event)
        data = {"seq": item.seq, "at_ms": item.at_ms, **event_to_dict(event)}
        kind = event.kind
        channels.write(
            event_topic(kind), f"sct.{kind}", event_schema(kind), data, item.at_ms, item.seq
        )
        if fold is not None and isinstance(event, ObsEvent):
            key = (event.run, event.agent)
            seen[key] = seen.get(key, 0) + 1
            _derive(fold, channels, item, event, (seen[key] - 1) % 100 == 0)
    writer.finish()  # type: ignore[no-untyped-call]
    return channels.messages


def _derive(fold: Fold, channels: _Channels, item: TimedEvent, event: Event, smcs: bool) -> None:
    model = fold.state(event.run, event.agent).model
    base = {"run": event.run, "t": getattr(event, "t", 0), "seq": item.seq}
    for h in model.histories:
        for label, value in model.belief_values(h).items():
            topic = f"/sct/{topic_part(event.agent)}/belief/h{h}/{topic_part(label)}"
            data = {**base, "object": label, "value": value}
            channels.write(topic, "sct.derived", DERIVED_SCHEMA, data, item.at_ms, item.seq)
        if smcs:
            topic = f"/sct/{topic_part(event.agent)}/smcs/h{h}"
            data = {**base, "value": model.n_smcs(h)}
            channels.write(topic, "sct.derived", DERIVED_SCHEMA, data, item.at_ms, item.seq)


def write_jsonl_before(events: Iterable[TimedEvent], out: TextIO) -> int:
    """The old JSON Lines export: ``json.dumps`` and two writes per event."""
    n = 0
    for item in events:
        data = {"seq": item.seq, "at_ms": item.at_ms, **event_to_dict(item.event)}
        out.write(json.dumps(data, separators=(",", ":"), allow_nan=False))
        out.write("\n")
        n += 1
    return n
