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
import itertools
import json
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import msgspec
import numpy as np
import numpy.typing as npt

from sct_model.events import EVENT_TYPES, Event, Kind, ObsEvent
from sct_model.fold import Fold, FoldError
from sct_model.model import SMCModel
from sensorimotor.store.errors import LogError
from sensorimotor.store.eventjson import EVENT_KIND_NAMES, RowLines, encode_event
from sensorimotor.store.logslice import LogSlice, Page, TimedEvent
from sensorimotor.store.mcapfold import DerivedFold, PageDerived, Refused
from sensorimotor.store.mcaptopics import (
    DERIVED_NAME,
    DERIVED_SCHEMA,
    DerivedMessages,
    belief_topic,
    smcs_topic,
    topic_part,
)
from sensorimotor.store.mcapwriter import ChunkWriter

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
    (:class:`~sensorimotor.store.eventjson.RowLines`); the derived channels come from the
    fold of the rows by columns where a stretch folds so, else of the events the rows make
    (:mod:`sensorimotor.store.mcapfold`).  ``at_seq`` is told the seq of the last row after
    each page."""
    part = part if part is not None else LogSlice()
    keeps_all = part == LogSlice()
    kinds = part.kinds
    lines = RowLines()
    if derived:
        return _write_pages(pages, out, part, derive_every, smcs_every, metadata, progress, at_seq)

    def items() -> Iterator[_Item]:
        for page in pages:
            rows, names, labels = page.rows, page.streams, page.labels
            messages = lines.lines(rows, names, labels)
            for row, message in zip(rows, messages, strict=True):
                seq, kind, at = int(row[0]), int(row[2]), int(row[9])
                name = EVENT_KIND_NAMES.get(kind)
                if not keeps_all and not _row_kept(part, kinds, seq, name, at):
                    name = None
                yield seq, at, None, name, message
            if at_seq is not None and rows:
                at_seq(int(rows[-1][0]))

    return _write(items(), out, False, derive_every, smcs_every, metadata, progress)


def _write_pages(
    pages: Iterable[Page],
    out: BinaryIO,
    part: LogSlice,
    derive_every: int,
    smcs_every: int,
    metadata: Mapping[str, str] | None,
    progress: Progress | None,
    at_seq: Callable[[int], None] | None,
) -> McapReport:
    """:func:`write_mcap_pages` with the derived channels: a page at a time, the fold by
    columns where it can (:class:`~sensorimotor.store.mcapfold.DerivedFold`), each page's
    messages put in seq order with numpy and added in one call (:class:`_PageWriter`)."""
    _check_every(derive_every, smcs_every)
    keeps_all = part == LogSlice()
    kinds = part.kinds
    lines = RowLines()
    report = McapReport()
    writer = ChunkWriter(out)
    writer.start(profile=PROFILE, library=LIBRARY)
    channels = _Channels(writer)
    derive = DerivedFold(derive_every, smcs_every)
    page_writer = _PageWriter(writer, channels)
    for page in pages:
        rows, names, labels = page.rows, page.streams, page.labels
        messages = lines.lines(rows, names, labels)
        kinds_of = [EVENT_KIND_NAMES.get(int(row[2])) for row in rows]
        if keeps_all:
            kept = [kind is not None for kind in kinds_of]
        else:
            kept = [
                kind is not None and _row_kept(part, kinds, int(row[0]), kind, int(row[9]))
                for row, kind in zip(rows, kinds_of, strict=True)
            ]
        try:
            derived = derive.page(rows, names, labels, kept)
        except Refused as refused:
            raise _refused(refused.seq, refused.error) from None
        page_writer.write(rows, messages, kinds_of, kept, derived)
        for k in range(0, len(rows), PROGRESS_EVERY):
            if progress is not None:
                progress(min(PROGRESS_EVERY, len(rows) - k))
        if at_seq is not None and rows:
            at_seq(int(rows[-1][0]))
    report.events = page_writer.events
    report.derived = page_writer.derived
    if metadata:
        writer.add_metadata(name="sct", data=dict(metadata))
    writer.finish()
    channels.report(report)
    return report


class _PageWriter:
    """The messages of a page in seq order (each event's, then those derived after it),
    added with :meth:`ChunkWriter.add_many`; a channel is registered just before its first
    message, as :func:`_write` registers it."""

    def __init__(self, writer: ChunkWriter, channels: _Channels) -> None:
        self.writer = writer
        self.channels = channels
        self.events = 0
        self.derived = 0

    def write(
        self,
        rows: Sequence[Sequence[Any]],
        messages: list[bytes],
        kinds: list[str | None],
        kept: list[bool],
        derived: PageDerived,
    ) -> None:
        n = len(rows)
        if n == 0:
            return
        keep = np.asarray(kept, dtype=bool)
        after = np.zeros(n, dtype=np.int64)  # derived messages after each row
        start = np.zeros(n, dtype=np.int64)  # where they begin in derived.data
        if derived.rows:
            at = np.asarray(derived.rows, dtype=np.int64)
            counts = np.asarray(derived.counts, dtype=np.int64)
            after[at] = counts
            start[at] = np.cumsum(counts) - counts
        events = [m for m, k in zip(messages, kept, strict=True) if k]
        topics = [_TOPIC_OF[k] for k, on in zip(kinds, kept, strict=True) if on and k]
        n_events = len(events)
        per_row = keep + after
        base = np.cumsum(per_row) - per_row  # the position of each row's first message
        total = int(per_row.sum())
        source = np.empty(total, dtype=np.int64)  # index into events + derived messages
        source[base[keep]] = np.arange(n_events)
        if derived.rows:
            with_after = np.flatnonzero(after)
            c = after[with_after]
            within = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
            source[np.repeat(base[with_after] + 1, c) + within] = (
                n_events + np.repeat(start[with_after], c) + within
            )
        row_of = np.repeat(np.arange(n), per_row)
        seq = np.fromiter((row[0] for row in rows), dtype=np.int64, count=n)[row_of]
        at_ms = np.fromiter((row[9] for row in rows), dtype=np.int64, count=n)[row_of]
        everything = events + derived.data
        all_topics = topics + derived.topics
        order = source.tolist()
        self._add(
            list(map(all_topics.__getitem__, order)),
            (at_ms * 1_000_000).astype(np.uint64),
            (seq & 0xFFFFFFFF).astype(np.uint32),
            list(map(everything.__getitem__, order)),
        )
        self.events += n_events
        self.derived += len(derived.data)

    def _add(
        self,
        topics: list[str],
        times: npt.NDArray[Any],
        sequences: npt.NDArray[Any],
        data: list[bytes],
    ) -> None:
        """Add messages in order, registering each new channel just before its first one."""
        ids = self.channels.ids
        channel = list(map(ids.get, topics, itertools.repeat(0)))
        first: dict[str, int] = {}  # the topics without a channel, and their first message
        if 0 in channel:
            for j, (c, topic) in enumerate(zip(channel, topics, strict=True)):
                if c == 0 and topic not in first:
                    first[topic] = j
        pos = 0
        for k, (topic, new) in enumerate([*first.items(), ("", len(channel))]):
            if k:  # messages whose channel was registered since they were listed
                channel[pos:new] = [
                    c or ids[t] for c, t in zip(channel[pos:new], topics[pos:new], strict=True)
                ]
            self.writer.add_many(
                channel[pos:new], times[pos:new], sequences[pos:new], data[pos:new]
            )
            if topic:
                kind = _EVENT_TOPICS.get(topic)
                if kind is None:
                    self.channels.channel(topic, DERIVED_NAME, DERIVED_SCHEMA)
                else:
                    self.channels.channel(topic, f"sct.{kind}", event_schema(kind))
            pos = new
        counts = self.channels.counts
        for c, m in enumerate(np.bincount(channel).tolist()):
            if m:
                counts[c - 1] += m


_EVENT_TOPICS = {event_topic(kind.label): kind.label for kind in Kind}
"""The event kind of each event channel."""
_TOPIC_OF = {kind: topic for topic, kind in _EVENT_TOPICS.items()}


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
    _check_every(derive_every, smcs_every)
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
                raise _refused(seq, exc) from None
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


def _check_every(derive_every: int, smcs_every: int) -> None:
    for name, every in (("derive_every", derive_every), ("smcs_every", smcs_every)):
        if every < 1:
            raise LogError(f"{name} {every}; allowed: an integer >= 1")


def _refused(seq: int, exc: FoldError) -> LogError:
    return LogError(
        f"seq {seq}: the fold refuses this event ({exc}); export without "
        "derived channels (--no-derived) or with the whole of its streams"
    )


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
