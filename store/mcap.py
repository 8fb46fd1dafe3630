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

docs/foxglove-layout.json plots these channels; ``sct monitor --foxglove`` serves the same
channels live (:class:`DerivedMessages` builds the derived messages of both). The file is
written by :class:`~sensorimotor.store.mcapwriter.ChunkWriter` (docs/performance.md, "Export").
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import msgspec

from sct_model.events import EVENT_TYPES, Event, ObsEvent
from sct_model.fold import Fold, FoldError
from sct_model.model import SMCModel
from sensorimotor.store.errors import LogError
from sensorimotor.store.eventjson import EVENT_KIND_NAMES, RowLines, encode_event
from sensorimotor.store.logslice import LogSlice, Page, TimedEvent
from sensorimotor.store.mcapwriter import ChunkWriter
from sensorimotor.store.recorder import stored_from_row

__all__ = [
    "DERIVED_NAME",
    "DERIVED_SCHEMA",
    "DerivedMessages",
    "McapReport",
    "Progress",
    "belief_topic",
    "event_schema",
    "event_topic",
    "smcs_topic",
    "topic_part",
    "write_mcap",
    "write_mcap_pages",
]

PROFILE = "sct"
LIBRARY = "sensorimotor (sct) mcap export"

_ENCODER = msgspec.json.Encoder()
DERIVED_NAME = "sct.derived"
"""The schema name of the derived channels."""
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


Progress = Callable[[int], None]
"""Called with the number of events read since the last call."""
PROGRESS_EVERY = 4096
"""Events between two progress calls."""


class _Channels:
    """Schemas and channels, registered on first use; messages per channel."""

    def __init__(self, writer: ChunkWriter) -> None:
        self.writer = writer
        self._schemas: dict[str, int] = {}
        self.ids: dict[str, int] = {}
        self.topics: list[str] = []
        self.counts: list[int] = []

    def channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
        """The id of ``topic``'s channel (0-based index in :attr:`counts`: id - 1)."""
        channel = self.ids.get(topic)
        if channel is None:
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                schema_id = self.writer.register_schema(
                    name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
                self._schemas[schema_name] = schema_id
            channel = self.writer.register_channel(topic, "json", schema_id)
            self.ids[topic] = channel
            self.topics.append(topic)
            self.counts.append(0)
        return channel

    def report(self, report: McapReport) -> None:
        report.channels = {t: n for t, n in zip(self.topics, self.counts, strict=True) if n}


class DerivedMessages:
    """The derived messages of one agent after an observation (module docstring): channel
    names, schema and JSON bytes, shared by the export and the live Foxglove server."""

    def __init__(self, run: str, agent: str) -> None:
        self.run = run
        self.agent = agent
        self._head = '{"run":' + _ENCODER.encode(run).decode()
        self._agent_part = topic_part(agent)
        self._labels: dict[str, str] = {}

    def belief_topic(self, h: int, label: str) -> str:
        return belief_topic(self.agent, h, label)

    def smcs_topic(self, h: int) -> str:
        return smcs_topic(self.agent, h)

    def belief(self, t: int, seq: int, label: str, value: float) -> bytes:
        lab = self._labels.get(label)
        if lab is None:
            lab = self._labels[label] = _ENCODER.encode(label).decode()
        return f'{self._head},"t":{t},"seq":{seq},"object":{lab},"value":{value!r}}}'.encode()

    def smcs(self, t: int, seq: int, value: int) -> bytes:
        return f'{self._head},"t":{t},"seq":{seq},"value":{value}}}'.encode()


def belief_topic(agent: str, h: int, label: str) -> str:
    """The channel of the belief in object ``label`` at history length ``h``."""
    return f"/sct/{topic_part(agent)}/belief/h{h}/{topic_part(label)}"


def smcs_topic(agent: str, h: int) -> str:
    """The channel of the number of SMCs at history length ``h``."""
    return f"/sct/{topic_part(agent)}/smcs/h{h}"


def write_mcap(
    events: Iterable[TimedEvent],
    out: BinaryIO,
    *,
    part: LogSlice | None = None,
    derived: bool = True,
    derive_every: int = 1,
    smcs_every: int = 100,
    metadata: Mapping[str, str] | None = None,
    progress: Progress | None = None,
) -> McapReport:
    """Write ``events`` (seq order) as MCAP to ``out`` (module docstring).

    ``events`` must hold every event of the streams in ``part`` when ``derived`` is on (the
    fold needs them all); only those ``part`` keeps are written to the event channels.
    ``derive_every``: belief after every n-th observation of an agent (1: all);
    ``smcs_every``: SMC counts after every n-th one.  ``progress`` is called with the number
    of events read since its last call (every few thousand, and at the end).
    """
    part = part if part is not None else LogSlice()
    keeps_all = part == LogSlice()

    def items() -> Iterator[_Item]:
        for item in events:
            keep = keeps_all or part.keeps(item)
            yield item.seq, item.at_ms, item.event, item.event.kind if keep else None, None

    return _write(items(), out, derived, derive_every, smcs_every, metadata, progress)


def write_mcap_pages(
    pages: Iterable[Page],
    out: BinaryIO,
    *,
    part: LogSlice | None = None,
    derived: bool = True,
    derive_every: int = 1,
    smcs_every: int = 100,
    metadata: Mapping[str, str] | None = None,
    progress: Progress | None = None,
    at_seq: Callable[[int], None] | None = None,
) -> McapReport:
    """:func:`write_mcap` of the rows of ``pages`` (:func:`~sensorimotor.store.logslice.read_pages`
    of the streams of ``part``, or of ``part`` itself without ``derived``): the same file.
    The event messages are written from the rows' columns where they can be
    (:class:`~sensorimotor.store.eventjson.RowLines`); events are made of the rows only for
    the fold of the derived channels.  ``at_seq`` is told the seq of the last row after each
    page."""
    part = part if part is not None else LogSlice()
    keeps_all = part == LogSlice()
    kinds = part.kinds
    lines = RowLines()

    def items() -> Iterator[_Item]:
        for page in pages:
            rows, names, labels = page.rows, page.streams, page.labels
            messages = lines.lines(rows, names, labels)
            for row, message in zip(rows, messages, strict=True):
                seq, kind, at = int(row[0]), int(row[2]), int(row[9])
                name = EVENT_KIND_NAMES.get(kind)
                if not keeps_all and not _row_kept(part, kinds, seq, name, at):
                    name = None
                event = stored_from_row(row[:9], names, labels).event if derived else None
                yield seq, at, event, name, message
            if at_seq is not None and rows:
                at_seq(int(rows[-1][0]))

    return _write(items(), out, derived, derive_every, smcs_every, metadata, progress)


def _row_kept(
    part: LogSlice, kinds: frozenset[str] | None, seq: int, kind: str | None, at: int
) -> bool:
    """Whether a row of a stream ``part`` names is in ``part`` (its kind, seq and time)."""
    return (
        (kinds is None or kind in kinds)
        and (part.first_seq is None or seq >= part.first_seq)
        and (part.last_seq is None or seq <= part.last_seq)
        and (part.since_ms is None or at >= part.since_ms)
        and (part.until_ms is None or at <= part.until_ms)
    )


_Item = tuple[int, int, Event | None, str | None, bytes | None]
"""(seq, at_ms, the event (None: not needed), its kind where it is written to its channel
(None: not written), its message where it is known already)."""


def _write(
    items: Iterable[_Item],
    out: BinaryIO,
    derived: bool,
    derive_every: int,
    smcs_every: int,
    metadata: Mapping[str, str] | None,
    progress: Progress | None,
) -> McapReport:
    for name, every in (("derive_every", derive_every), ("smcs_every", smcs_every)):
        if every < 1:
            raise LogError(f"{name} {every}; allowed: an integer >= 1")
    report = McapReport()
    writer = ChunkWriter(out)
    writer.start(profile=PROFILE, library=LIBRARY)
    channels = _Channels(writer)
    counts = channels.counts
    add = writer.add
    fold = Fold() if derived else None
    agents: dict[tuple[str, str], _Agent] = {}
    kind_channel: dict[str, int] = {}
    read = 0
    for seq, at_ms, event, kind, message in items:
        read += 1
        if progress is not None and read >= PROGRESS_EVERY:
            progress(read)
            read = 0
        if fold is not None and event is not None:
            try:
                fold.apply(event)
            except FoldError as exc:
                raise LogError(
                    f"seq {seq}: the fold refuses this event ({exc}); export without "
                    "derived channels (--no-derived) or with the whole of its streams"
                ) from None
        if kind is None:
            continue
        channel = kind_channel.get(kind)
        if channel is None:
            channel = channels.channel(event_topic(kind), f"sct.{kind}", event_schema(kind))
            kind_channel[kind] = channel
        ns = at_ms * 1_000_000
        if message is None:
            assert event is not None
            message = encode_event(event, seq, at_ms)
        add(channel, ns, seq & 0xFFFFFFFF, message)
        counts[channel - 1] += 1
        report.events += 1
        if fold is not None and type(event) is ObsEvent:
            key = (event.run, event.agent)
            agent = agents.get(key)
            if agent is None:
                agent = agents[key] = _Agent(event.run, event.agent)
            n = agent.seen
            agent.seen = n + 1
            belief, smcs = n % derive_every == 0, n % smcs_every == 0
            if belief or smcs:
                model = fold.state(event.run, event.agent).model
                report.derived += agent.write(model, channels, event.t, seq, ns, belief, smcs)
    if progress is not None and read:
        progress(read)
    if metadata:
        writer.add_metadata(name="sct", data=dict(metadata))
    writer.finish()
    channels.report(report)
    return report


class _Agent:
    """One agent's derived channels in an export."""

    def __init__(self, run: str, agent: str) -> None:
        self.seen = 0
        self.messages = DerivedMessages(run, agent)
        self._belief: dict[tuple[int, str], int] = {}
        self._smcs: dict[int, int] = {}

    def write(
        self,
        model: SMCModel,
        channels: _Channels,
        t: int,
        seq: int,
        ns: int,
        belief: bool,
        smcs: bool,
    ) -> int:
        """Write the belief (and SMC count) messages after observation ``seq``; how many."""
        messages, add, counts = self.messages, channels.writer.add, channels.counts
        sequence = seq & 0xFFFFFFFF
        n = 0
        for h in model.histories:
            if belief:
                for label, value in model.belief_values(h).items():
                    channel = self._belief.get((h, label))
                    if channel is None:
                        topic = messages.belief_topic(h, label)
                        channel = channels.channel(topic, DERIVED_NAME, DERIVED_SCHEMA)
                        self._belief[(h, label)] = channel
                    add(channel, ns, sequence, messages.belief(t, seq, label, value))
                    counts[channel - 1] += 1
                    n += 1
            if smcs:
                channel = self._smcs.get(h)
                if channel is None:
                    topic = messages.smcs_topic(h)
                    channel = self._smcs[h] = channels.channel(topic, DERIVED_NAME, DERIVED_SCHEMA)
                add(channel, ns, sequence, messages.smcs(t, seq, model.n_smcs(h)))
                counts[channel - 1] += 1
                n += 1
        return n
