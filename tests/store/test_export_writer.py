"""The chunked MCAP writer of the export: what the ``mcap`` readers read back, through the
indexes (seeking) and as a stream, over many chunks; CRCs and statistics checked."""

from __future__ import annotations

import io

from mcap.reader import NonSeekingReader, SeekingReader

from sensorimotor.store.mcapwriter import ChunkWriter


def written(chunk_size: int) -> tuple[bytes, list[tuple[int, int, int, bytes]]]:
    out = io.BytesIO()
    writer = ChunkWriter(out, chunk_size=chunk_size)
    writer.start(profile="sct", library="test")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/t{i}", "json", schema) for i in range(3)]
    sent = []
    for k in range(2000):
        channel = channels[k % 3] if k > 10 else channels[0]  # /t1, /t2 appear mid-chunk
        data = b'{"k":%d}' % k
        writer.add(channel, 1_000_000 * (k + 5), k, data)
        sent.append((channel, 1_000_000 * (k + 5), k, data))
    writer.add_metadata("sct", {"log": "x"})
    writer.finish()
    return out.getvalue(), sent


def test_every_message_reads_back_by_index_and_as_a_stream() -> None:
    data, sent = written(chunk_size=4096)
    seeking = SeekingReader(io.BytesIO(data), validate_crcs=True)
    summary = seeking.get_summary()
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    assert stats.message_count == len(sent) and stats.chunk_count > 5
    assert stats.channel_message_counts == {c: sum(s[0] == c for s in sent) for c in (1, 2, 3)}
    assert (stats.message_start_time, stats.message_end_time) == (sent[0][1], sent[-1][1])
    got = [(m.channel_id, m.log_time, m.sequence, m.data) for _, _, m in seeking.iter_messages()]
    assert got == sent
    assert [m.publish_time for _, _, m in seeking.iter_messages()] == [s[1] for s in sent]
    by_topic = [m.data for _, _, m in seeking.iter_messages(topics=["/t1"])]
    assert by_topic == [s[3] for s in sent if s[0] == 2]
    metadata = list(seeking.iter_metadata())
    assert [(m.name, m.metadata) for m in metadata] == [("sct", {"log": "x"})]
    streamed = NonSeekingReader(io.BytesIO(data), validate_crcs=True)
    assert [
        (m.channel_id, m.log_time, m.sequence, m.data) for _, _, m in streamed.iter_messages()
    ] == sent


def test_an_empty_file_is_valid() -> None:
    out = io.BytesIO()
    writer = ChunkWriter(out)
    writer.start(profile="sct", library="test")
    writer.finish()
    reader = SeekingReader(io.BytesIO(out.getvalue()), validate_crcs=True)
    assert list(reader.iter_messages()) == []


def test_add_many_writes_what_add_writes() -> None:
    """The same file, message by message or in batches of any size, chunks cut mid-batch, a
    channel registered between batches (where ``add`` would have met its first message)."""
    import numpy as np

    rng = np.random.default_rng(1)
    sizes = rng.integers(1, 300, size=3000)
    messages = [
        (int(rng.integers(1, 4)), 1_000_000 * (k // 3 + 7), k, b"x" * int(n))
        for k, n in enumerate(sizes)
    ]
    late = 1700  # channel 4 from here
    messages[late:] = [(4 if k % 5 == 0 else c, t, k, d) for c, t, k, d in messages[late:]]

    def write(batches: list[int] | None) -> bytes:
        out = io.BytesIO()
        writer = ChunkWriter(out, chunk_size=2048)
        writer.start(profile="sct", library="test")
        schema = writer.register_schema("s", "jsonschema", b"{}")
        for i in range(3):
            writer.register_channel(f"/t{i}", "json", schema)
        if batches is None:
            for k, (c, t, s, d) in enumerate(messages):
                if k == late:
                    writer.register_channel("/late", "json", schema)
                writer.add(c, t, s, d)
        else:
            pos = 0
            for cut in [*batches, len(messages)]:
                part = messages[pos:cut]
                writer.add_many(
                    [m[0] for m in part], [m[1] for m in part], [m[2] for m in part],
                    [m[3] for m in part],
                )  # fmt: skip
                if cut == late:
                    writer.register_channel("/late", "json", schema)
                pos = cut
        writer.finish()
        return out.getvalue()

    one_by_one = write(None)
    assert write([late]) == one_by_one
    assert write([5, 6, 900, late, late + 1, 2999]) == one_by_one
    assert SeekingReader(io.BytesIO(one_by_one), validate_crcs=True).get_summary() is not None
