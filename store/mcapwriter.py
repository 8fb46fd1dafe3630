"""A chunked MCAP writer for many small messages: one Python call and one ``struct`` pack per
message.

The ``mcap`` package's :class:`mcap.writer.Writer` builds a record object and several small
writes for every message, which made it most of an export's time (docs/performance.md,
"Export").  This writer assembles a chunk's message records in a list, joins and compresses
the chunk (zstd where ``zstandard`` is installed, as ``mcap`` itself does) and builds its
message indexes in one ``struct`` call per channel; every other record (header, schemas,
channels, chunk records, statistics, indexes, footer) is the ``mcap`` package's own.  The file
has the layout of the package's writer with its defaults (chunks of about 1 MiB, message and
chunk indexes, schemas and channels repeated in the summary, summary offsets, CRCs of chunks
and summary), and the ``mcap`` reader and Foxglove read it as they read that one (tested).

Offsets are counted here, so ``out`` need not be seekable (a pipe works).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping, Sequence
from itertools import chain
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

zstandard: Any
try:
    import zstandard
except ImportError:  # pragma: no cover - zstandard comes with mcap
    zstandard = None

__all__ = ["MAGIC", "ChunkWriter"]

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 1 << 20
"""Uncompressed bytes of messages per chunk (the ``mcap`` writer's default)."""
_HEAD = struct.Struct("<BQHIQQ")
"""A message record's head: opcode, record length, channel, sequence, log and publish time."""
_HEAD_LEN = _HEAD.size
_MESSAGE = int(Opcode.MESSAGE)
_FIXED = 2 + 4 + 8 + 8
"""Bytes of a message record after its length field, before its data."""
_HEADS = np.dtype(
    [
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log", "<u8"),
        ("publish", "<u8"),
    ]
)
""":data:`_HEAD` as a numpy record (packed, as ``struct`` packs it)."""


class ChunkWriter:
    """Write an MCAP file: :meth:`start`, register schemas and channels, :meth:`add` messages,
    :meth:`add_metadata`, :meth:`finish` (the ``mcap`` writer's calls, minus its per-message
    cost)."""

    def __init__(self, out: BinaryIO, chunk_size: int = CHUNK_SIZE, compress: bool = True) -> None:
        self._out = out
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor() if compress and zstandard is not None else None
        self._pos = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._messages = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._reset_chunk()

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._size = 0
        self._index: dict[int, list[int]] = {}
        self._chunk_start: int | None = None
        self._chunk_end = 0

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _record(self, record: Any) -> int:
        """Write one ``mcap`` record object; its length in bytes."""
        builder = RecordBuilder()
        record.write(builder)
        data: bytes = builder.end()  # type: ignore[no-untyped-call]
        self._write(data)
        return len(data)

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={},
        )
        self._channels.append(channel)
        self._channel_counts[channel.id] = 0
        self._record(channel)  # before the chunk that holds its first message
        return channel.id

    def add(self, channel: int, time_ns: int, sequence: int, data: bytes) -> None:
        """One message; its log and publish time are ``time_ns``."""
        index = self._index.get(channel)
        if index is None:
            index = self._index[channel] = []
        index.append(time_ns)
        index.append(self._size)
        self._parts.append(
            _HEAD.pack(_MESSAGE, _FIXED + len(data), channel, sequence, time_ns, time_ns)
        )
        self._parts.append(data)
        self._size += _HEAD_LEN + len(data)
        if self._chunk_start is None or time_ns < self._chunk_start:
            self._chunk_start = time_ns
        if time_ns > self._chunk_end:
            self._chunk_end = time_ns
        if self._size >= self._chunk_size:
            self._finish_chunk()

    def add_many(
        self,
        channels: Sequence[int] | npt.NDArray[Any],
        times_ns: Sequence[int] | npt.NDArray[Any],
        sequences: Sequence[int] | npt.NDArray[Any],
        data: Sequence[bytes],
    ) -> None:
        """:meth:`add` of each message in turn (the same bytes, the same chunks), the heads
        and indexes of a chunk's share built with numpy."""
        n = len(data)
        if n == 0:
            return
        channel = np.asarray(channels, dtype=np.uint16)
        times = np.asarray(times_ns, dtype=np.uint64)
        sequence = np.asarray(sequences, dtype=np.uint32)
        lengths = np.fromiter(map(len, data), dtype=np.int64, count=n)
        ends = np.cumsum(lengths + _HEAD_LEN)  # bytes of messages 0..j
        pos = 0
        while pos < n:
            done = int(ends[pos - 1]) if pos else 0
            # the chunk ends with the first message that brings it to chunk_size
            last = int(np.searchsorted(ends, self._chunk_size - self._size + done, side="left"))
            stop = min(last + 1, n)
            offsets = self._size + np.concatenate(([0], ends[pos : stop - 1] - done))
            heads = np.empty(stop - pos, dtype=_HEADS)
            heads["op"] = _MESSAGE
            heads["length"] = lengths[pos:stop] + _FIXED
            heads["channel"] = channel[pos:stop]
            heads["sequence"] = sequence[pos:stop]
            heads["log"] = heads["publish"] = times[pos:stop]
            packed = heads.tobytes()
            cut = [packed[k : k + _HEAD_LEN] for k in range(0, len(packed), _HEAD_LEN)]
            self._parts.append(b"".join(chain.from_iterable(zip(cut, data[pos:stop], strict=True))))
            self._size += int(ends[stop - 1]) - done
            self._index_many(channel[pos:stop], times[pos:stop], offsets)
            low, high = int(times[pos:stop].min()), int(times[pos:stop].max())
            if self._chunk_start is None or low < self._chunk_start:
                self._chunk_start = low
            if high > self._chunk_end:
                self._chunk_end = high
            if self._size >= self._chunk_size:
                self._finish_chunk()
            pos = stop

    def _index_many(
        self, channel: npt.NDArray[Any], times: npt.NDArray[Any], offsets: npt.NDArray[Any]
    ) -> None:
        """The message index entries of messages of one chunk, channels in the order of
        their first message (as :meth:`add` makes them)."""
        present, first = np.unique(channel, return_index=True)
        for c in present[np.argsort(first)].tolist():
            at = channel == c
            pairs = np.empty((int(np.count_nonzero(at)), 2), dtype=np.uint64)
            pairs[:, 0] = times[at]
            pairs[:, 1] = offsets[at]
            index = self._index.get(c)
            if index is None:
                index = self._index[c] = []
            index.extend(pairs.ravel().tolist())

    def _finish_chunk(self) -> None:
        if not self._parts:
            return
        data = b"".join(self._parts)
        packed = self._zstd.compress(data) if self._zstd is not None else data
        start = self._chunk_start if self._chunk_start is not None else 0
        chunk = Chunk(
            message_start_time=start,
            message_end_time=self._chunk_end,
            uncompressed_size=len(data),
            uncompressed_crc=zlib.crc32(data),
            compression="zstd" if self._zstd is not None else "",
            data=packed,
        )
        chunk_offset = self._pos
        chunk_length = self._record(chunk)
        index_offset = self._pos
        offsets: dict[int, int] = {}
        pieces: list[bytes] = []
        at = self._pos
        for channel, pairs in self._index.items():
            offsets[channel] = at
            n = len(pairs) // 2
            self._channel_counts[channel] += n
            pieces.append(
                struct.pack(
                    f"<BQHI{2 * n}Q", int(Opcode.MESSAGE_INDEX), 6 + 16 * n, channel, 16 * n, *pairs
                )
            )
            at += len(pieces[-1])
        self._write(b"".join(pieces))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=self._chunk_end,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._pos - index_offset,
                compression=chunk.compression,
                compressed_size=len(packed),
                uncompressed_size=len(data),
            )
        )
        self._messages += sum(len(p) for p in self._index.values()) // 2
        if self._start_time is None or start < self._start_time:
            self._start_time = start
        self._end_time = max(self._end_time, self._chunk_end)
        self._reset_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._finish_chunk()
        offset = self._pos
        length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer (``out`` stays open)."""
        self._finish_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []
        statistics = Statistics(
            message_count=self._messages,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time or 0,
            message_end_time=self._end_time,
            channel_message_counts={k: v for k, v in self._channel_counts.items() if v},
        )
        groups: list[tuple[Opcode, list[Any]]] = [
            (Opcode.SCHEMA, list(self._schemas)),
            (Opcode.CHANNEL, list(self._channels)),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        for opcode, records in groups:
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=builder.count - group_start,
                )
            )
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary: bytes = builder.end()  # type: ignore[no-untyped-call]
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack(
                "<BQQQ", int(Opcode.FOOTER), 8 + 8 + 4, summary_start, summary_offset_start
            ),
            crc,
        )
        self._write(summary)
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._write(MAGIC)
