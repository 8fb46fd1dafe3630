"""The archive's segments: sealed events kept in compressed files beside the database, and
read back before the live rows, so that archive and database read as one log.

A segment holds the events with ``first_seq <= seq <= last_seq`` (every seq up to its
``last_seq`` that the database no longer holds), one row of ``sct_segments`` each: the file
name (relative to the archive folder), the number of events, the file's size and SHA-256,
and per stream and kind what ``sct log info`` shows.  Segments are contiguous: each begins
after the one before, and every live row lies after the last (:func:`archived_through`).

A segment file is an MCAP file (zstd chunks): one channel ``/sct/archive`` whose messages are
blocks of up to :data:`BLOCK_ROWS` rows, each row's stored columns (``sct_events``'
``seq, stream, ep, kind, v, t, x, label, at, payload``; ``dig`` is the payload's digest) as
one little-endian array per column, ``seq``, ``t`` and ``at`` as differences from the row
before, each in the narrowest integer type its values fit; the payloads as templates whose
floats (an observation's ``raw`` profile) are taken out into one float64 array stored byte
plane by byte plane (where the template gives the text back exactly, else the text itself);
a metadata record ``sct`` names the streams and labels the ids stand for.  Every read checks
the file against its row (present, size, SHA-256, the number of events and the seq range)
and names the file and what is wrong in a :class:`LogError`: nothing archived is ever
silently skipped.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import struct
import weakref
from collections.abc import Collection, Generator, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from sqlalchemy import Connection, Engine, select, text

from sensorimotor.store import schema
from sensorimotor.store.codec import column_versions
from sensorimotor.store.engine import sqlite_path
from sensorimotor.store.errors import BrokenEvent, LogError
from sensorimotor.store.recorder import StoredEvent, stored_from_row


class SqlLog(Protocol):
    """What the archive uses of :class:`sensorimotor.store.log.SqlLog` (which reads through
    this module, so it is not imported here)."""

    engine: Engine
    where: str
    dialect: str

    def read_tx(self) -> AbstractContextManager[Connection]: ...

    def stream_names(self, conn: Connection | None = None) -> dict[int, tuple[str, str]]: ...

    def label_names(self, conn: Connection | None = None) -> dict[int, str]: ...


__all__ = [
    "Rows",
    "Segment",
    "archive_folder",
    "archived_through",
    "read_archived",
    "read_segment",
    "segments",
    "verify_archive",
]

FOLDER_SUFFIX = ".archive"
"""A SQLite log ``sct.db`` keeps its segments in the folder ``sct.db.archive``."""
ARCHIVE_DIR_KEY = "archive_dir"
"""``sct_meta`` key: the archive folder of a PostgreSQL log (it has no file to sit beside)."""
ENCODING = "sct-columns-1"
"""The MCAP schema and message encoding of a segment's blocks."""
TOPIC = "/sct/archive"
BLOCK_ROWS = 1 << 16
COLUMNS = ("seq", "stream", "ep", "kind", "v", "t", "x", "label", "at")
"""The integer columns of a segment, in its blocks' order; ``payload`` follows them.  The
``dig`` column is left out: it is the payload's digest (:func:`sensorimotor.store.codec.digest`)."""
_DELTA = frozenset({"seq", "t", "at"})
_TYPES = (np.int8, np.int16, np.int32, np.int64)
_HEAD = struct.Struct("<I")

I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Segment:
    """One row of ``sct_segments``."""

    id: int
    first_seq: int
    last_seq: int
    events: int
    file: str
    sha256: str
    bytes: int
    summary: list[list[int]]
    """Per (stream, kind): stream, kind, count, min seq, max seq, max ep, min t, max t, min at,
    max at (``sct log info``'s figures of the rows it holds)."""


@dataclass(frozen=True, slots=True)
class Rows:
    """Stored rows as columns (one entry per row, seq order) and their payloads."""

    columns: dict[str, I64]
    payload: list[str | None]

    def __len__(self) -> int:
        return len(self.payload)

    def __getitem__(self, name: str) -> I64:
        return self.columns[name]

    def take(self, keep: npt.NDArray[np.bool_]) -> Rows:
        """The rows where ``keep`` is true."""
        where = np.flatnonzero(keep)
        return Rows(
            {name: col[where] for name, col in self.columns.items()},
            [self.payload[i] for i in where.tolist()],
        )

    def tuples(self) -> Iterator[tuple[Any, ...]]:
        """The rows as ``(seq, stream, kind, v, t, x, label, payload, ep, at)``: the layout
        of :class:`sensorimotor.store.logslice.Page` rows (its first nine make an event)."""
        c = self.columns
        names = ("seq", "stream", "kind", "v", "t", "x", "label")
        lists = [c[name].tolist() for name in names]
        return zip(*lists, self.payload, c["ep"].tolist(), c["at"].tolist(), strict=True)


def concat(parts: Sequence[Rows]) -> Rows:
    """The rows of ``parts`` one after the other."""
    if len(parts) == 1:
        return parts[0]
    columns = {
        name: np.concatenate([p.columns[name] for p in parts]) if parts else np.zeros(0, np.int64)
        for name in COLUMNS
    }
    return Rows(columns, [value for p in parts for value in p.payload])


# -- the table ---------------------------------------------------------------------------
_TABLED: weakref.WeakSet[Engine] = weakref.WeakSet()
"""Engines whose log is known to have ``sct_segments`` (a table is never dropped)."""


def _has_table(conn: Connection) -> bool:
    engine = conn.engine
    if engine in _TABLED:
        return True
    if conn.dialect.name == "sqlite":
        found = conn.exec_driver_sql(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'sct_segments'"
        ).first()
    else:
        found = conn.exec_driver_sql("SELECT to_regclass('sct_segments')").scalar()
    if found:
        _TABLED.add(engine)
    return bool(found)


def archived_through(conn: Connection) -> int:
    """The last seq the archive holds (0: nothing archived); every live row lies after it."""
    if not _has_table(conn):
        return 0
    return int(conn.exec_driver_sql("SELECT max(last_seq) FROM sct_segments").scalar() or 0)


def segments(conn: Connection) -> list[Segment]:
    """The segments in seq order."""
    if not _has_table(conn):
        return []
    t = schema.segments
    query = select(
        t.c.id,
        t.c.first_seq,
        t.c.last_seq,
        t.c.events,
        t.c.file,
        t.c.sha256,
        t.c.bytes,
        t.c.summary,
    ).order_by(t.c.first_seq)
    return [
        Segment(int(i), int(lo), int(hi), int(n), str(f), str(h), int(b), json.loads(str(s)))
        for i, lo, hi, n, f, h, b, s in conn.execute(query)
    ]


def archive_folder(log: SqlLog, conn: Connection) -> Path | None:
    """Where the log's segments are: beside a SQLite file (``<file>.archive``), or the folder
    a PostgreSQL log records (None: it records none yet)."""
    path = sqlite_path(log.engine.url)
    if path is not None:
        return Path(f"{path}{FOLDER_SUFFIX}")
    row = conn.execute(
        text("SELECT value FROM sct_meta WHERE key = :k"), {"k": ARCHIVE_DIR_KEY}
    ).first()
    return None if row is None else Path(str(row[0]))


# -- the file format ---------------------------------------------------------------------
def _narrow(values: I64) -> npt.NDArray[Any]:
    if not len(values):
        return values.astype(np.int8)
    lo, hi = int(values.min()), int(values.max())
    for kind in _TYPES:
        info = np.iinfo(kind)
        if info.min <= lo and hi <= info.max:
            return values.astype(kind)
    return values  # pragma: no cover - int64 holds every stored value


def encode_block(rows: Rows, lo: int, hi: int) -> bytes:
    """Rows ``lo:hi`` of ``rows`` as one block message."""
    parts: list[bytes] = []
    head: dict[str, Any] = {"n": hi - lo, "columns": []}
    for name in COLUMNS:
        values = rows.columns[name][lo:hi].astype(np.int64)
        if name in _DELTA and len(values):
            values = np.diff(values, prepend=np.int64(0))
        narrow = _narrow(values)
        data = narrow.astype(narrow.dtype.newbyteorder("<")).tobytes()
        head["columns"].append([name, narrow.dtype.str.lstrip("<|="), len(data)])
        parts.append(data)
    texts = rows.payload[lo:hi]
    floats: list[float] = []
    counts: list[int] = []
    templates: list[bytes] = []
    for value in texts:
        template, taken = ("", 0) if value is None else _template(value, floats)
        counts.append(taken)
        templates.append(template.encode())
    lengths = np.array([-1 if p is None else len(e) for p, e in zip(texts, templates, strict=True)])
    for name, values in (("lengths", lengths), ("floats_per_row", np.array(counts))):
        narrow = _narrow(values.astype(np.int64))
        head[name] = [narrow.dtype.str.lstrip("<|="), narrow.nbytes]
        parts.append(narrow.astype(narrow.dtype.newbyteorder("<")).tobytes())
    planes = np.array(floats, dtype="<f8").view(np.uint8).reshape(-1, 8).T  # byte planes
    head["floats"] = len(floats)
    parts.append(np.ascontiguousarray(planes).tobytes())
    parts.append(b"".join(templates))
    header = json.dumps(head, separators=(",", ":")).encode()
    return _HEAD.pack(len(header)) + header + b"".join(parts)


_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?')
"""A JSON string (left as it is) or a JSON number."""
_HOLE = "\x00"
"""Where a payload's template had a float (JSON text never holds a raw NUL)."""


def _template(text: str, floats: list[float]) -> tuple[str, int]:
    """``text`` with each float that prints back as it is written replaced by a hole (the
    float appended to ``floats``), and how many; the text itself where that would not give
    it back exactly."""
    found: list[float] = []

    def hole(match: re.Match[str]) -> str:
        token = match.group(0)
        if token[0] != '"' and ("." in token or "e" in token or "E" in token):
            value = float(token)
            if repr(value) == token:
                found.append(value)
                return _HOLE
        return token

    if _HOLE in text:
        return text, 0
    template = _TOKEN.sub(hole, text)
    if not found or _fill(template, [repr(v) for v in found]) != text:
        return text, 0
    floats.extend(found)
    return template, len(found)


def _fill(template: str, values: list[str]) -> str:
    """``template`` with its holes filled by ``values``, in order."""
    pieces = template.split(_HOLE)
    out = [pieces[0]]
    for value, piece in zip(values, pieces[1:], strict=True):
        out.append(value)
        out.append(piece)
    return "".join(out)


def decode_block(data: bytes) -> Rows:
    """The rows of a block message; ValueError where it is not one."""
    (size,) = _HEAD.unpack_from(data, 0)
    head = json.loads(data[_HEAD.size : _HEAD.size + size])
    at = _HEAD.size + size
    n = int(head["n"])
    columns: dict[str, I64] = {}
    for name, dtype, nbytes in head["columns"]:
        values = np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<"), count=n, offset=at)
        at += int(nbytes)
        column = values.astype(np.int64)
        if name in _DELTA:
            column = np.cumsum(column)
        columns[str(name)] = column
    if set(columns) != set(COLUMNS):
        raise ValueError(f"block columns {sorted(columns)}, not {sorted(COLUMNS)}")
    arrays = []
    for name in ("lengths", "floats_per_row"):
        dtype, nbytes = head[name]
        arrays.append(
            np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<"), count=n, offset=at)
        )
        at += int(nbytes)
    lengths, counts = arrays
    n_floats = int(head["floats"])
    planes = np.frombuffer(data, dtype=np.uint8, count=8 * n_floats, offset=at)
    at += 8 * n_floats
    floats = np.ascontiguousarray(planes.reshape(8, n_floats).T).view("<f8").ravel()
    printed = [repr(v) for v in floats.tolist()]
    taken = 0
    payload: list[str | None] = []
    for length, count in zip(lengths.tolist(), counts.tolist(), strict=True):
        if length < 0:
            payload.append(None)
            continue
        text = data[at : at + length].decode()
        at += length
        if count:
            text = _fill(text, printed[taken : taken + count])
            taken += count
        payload.append(text)
    if at != len(data) or taken != n_floats:
        raise ValueError(f"block of {len(data)} bytes holds {at}")
    return Rows(columns, payload)


def write_segment(
    path: Path,
    rows: Rows,
    streams: Mapping[int, tuple[str, str]],
    labels: Mapping[int, str],
) -> tuple[str, int]:
    """Write ``rows`` as a segment file at ``path`` (through a temporary file, fsynced, then
    renamed into place and the folder fsynced); its SHA-256 and size."""
    from mcap.writer import CompressionType, Writer

    buffer = io.BytesIO()
    writer = Writer(buffer, chunk_size=4 << 20, compression=CompressionType.ZSTD)
    writer.start(profile="sct", library="sct archive")
    schema_id = writer.register_schema(ENCODING, ENCODING, b"")
    channel = writer.register_channel(TOPIC, ENCODING, schema_id)
    used_streams = sorted(set(rows["stream"].tolist()))
    used_labels = sorted(set(rows["label"].tolist()) - {0})
    writer.add_metadata(
        "sct",
        {
            "streams": json.dumps({str(s): list(streams[s]) for s in used_streams}),
            "labels": json.dumps({str(i): labels[i] for i in used_labels}),
        },
    )
    at_ns = rows["at"] * 1_000_000
    for block, lo in enumerate(range(0, len(rows), BLOCK_ROWS)):
        hi = min(lo + BLOCK_ROWS, len(rows))
        stamp = int(at_ns[lo])
        writer.add_message(channel, stamp, encode_block(rows, lo, hi), stamp, sequence=block)
    writer.finish()  # type: ignore[no-untyped-call]
    data = buffer.getvalue()
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_folder(path.parent)
    return hashlib.sha256(data).hexdigest(), len(data)


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_segment(folder: Path, segment: Segment) -> Rows:
    """The rows of ``segment``, checked against its row; :class:`LogError` naming the file
    and what is wrong (missing, size, checksum, not a segment, count or seq range)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = folder / segment.file
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LogError(
            f"archive segment {path} (seq {segment.first_seq}..{segment.last_seq}, "
            f"{segment.events} events) is missing"
        ) from None
    except OSError as exc:
        raise LogError(f"archive segment {path}: cannot read it ({exc.strerror or exc})") from None
    if len(data) != segment.bytes:
        raise LogError(
            f"archive segment {path} has {len(data)} bytes, the log records {segment.bytes} "
            "(truncated or replaced)"
        )
    digest = hashlib.sha256(data).hexdigest()
    if digest != segment.sha256:
        raise LogError(
            f"archive segment {path}: SHA-256 {digest[:16]}..., the log records "
            f"{segment.sha256[:16]}... (the file was altered)"
        )
    try:
        reader = make_reader(io.BytesIO(data))
        blocks = [decode_block(message.data) for _s, _c, message in reader.iter_messages()]
    except (McapError, ValueError, KeyError, TypeError, struct.error) as exc:
        raise LogError(f"archive segment {path} is not a readable segment ({exc})") from None
    rows = concat(blocks) if blocks else _empty()
    seq = rows["seq"]
    if len(rows) != segment.events:
        raise LogError(
            f"archive segment {path} holds {len(rows)} events, the log records {segment.events}"
        )
    if len(rows) and (
        int(seq[0]) < segment.first_seq
        or int(seq[-1]) > segment.last_seq
        or bool((np.diff(seq) <= 0).any())
    ):
        raise LogError(
            f"archive segment {path}: its events are not seq {segment.first_seq}.."
            f"{segment.last_seq} in order"
        )
    return rows


def _empty() -> Rows:
    return Rows({name: np.zeros(0, np.int64) for name in COLUMNS}, [])


def verify_archive(log: SqlLog) -> list[dict[str, Any]]:
    """Every segment that does not read back as its row says, with its file and why; an
    empty list for a sound archive (or none)."""
    with log.read_tx() as conn:
        found = segments(conn)
        folder = archive_folder(log, conn)
    problems: list[dict[str, Any]] = []
    expected_first = 1
    for segment in found:
        where = str((folder or Path("?")) / segment.file)
        if segment.first_seq != expected_first:
            problems.append(
                {
                    "file": where,
                    "why": f"begins at seq {segment.first_seq}, after a segment that ends at "
                    f"{expected_first - 1}",
                }
            )
        expected_first = segment.last_seq + 1
        if folder is None:
            problems.append({"file": where, "why": "the log records no archive folder"})
            continue
        try:
            read_segment(folder, segment)
        except LogError as exc:
            problems.append({"file": where, "why": str(exc)})
    return problems


# -- reading, for the readers of the log -------------------------------------------------
def covering(log: SqlLog, conn: Connection, lo: int, hi: int) -> tuple[Path, list[Segment]]:
    """The folder and the segments that hold seqs in ``lo < seq <= hi`` (in ``conn``'s
    transaction)."""
    found = [s for s in segments(conn) if s.last_seq > lo and s.first_seq <= hi]
    folder = archive_folder(log, conn)
    if found and folder is None:
        raise LogError(f"{log.where}: the log has archive segments but records no folder")
    return folder or Path("."), found


def archived_rows(
    log: SqlLog,
    lo: int,
    hi: int,
    *,
    streams: Collection[int] | None = None,
    kinds: Collection[int] | None = None,
    since_ms: int | None = None,
    until_ms: int | None = None,
    found: tuple[Path, list[Segment]] | None = None,
) -> Iterator[Rows]:
    """The archived rows with ``lo < seq <= hi`` (and the filters), a segment at a time;
    ``found``: :func:`covering`'s answer where the caller has it."""
    if found is None:
        with log.read_tx() as conn:
            found = covering(log, conn, lo, hi)
    folder, chosen = found
    wanted = None if streams is None else {int(s) for s in streams}
    for segment in chosen:
        if wanted is not None and not wanted & {int(row[0]) for row in segment.summary}:
            continue  # none of the streams asked for (its summary says): not read
        rows = read_segment(folder, segment)
        seq = rows["seq"]
        keep = (seq > lo) & (seq <= hi)
        if streams is not None:
            keep &= np.isin(rows["stream"], np.fromiter(streams, np.int64))
        if kinds is not None:
            keep &= np.isin(rows["kind"], np.fromiter(kinds, np.int64))
        if since_ms is not None:
            keep &= rows["at"] >= since_ms
        if until_ms is not None:
            keep &= rows["at"] <= until_ms
        yield rows if bool(keep.all()) else rows.take(keep)


def read_archived(
    log: SqlLog,
    lo: int,
    hi: int,
    streams: Collection[int] | None,
    skip: Any,
) -> Generator[StoredEvent, None, int]:
    """:meth:`SqlLog.read`'s events with ``lo < seq <= hi`` from the archive; returns ``hi``
    (where the live rows take over).  ``skip``: as ``SqlLog.read``'s ``on_broken``."""
    names = log.stream_names()
    labels = log.label_names()
    for rows in archived_rows(log, lo, hi, streams=streams):
        for row in rows.tuples():
            try:
                yield stored_from_row(row[:9], names, labels)
            except BrokenEvent as exc:
                if skip is None:
                    raise
                seq = int(row[0])
                skip(seq, str(exc).removeprefix(f"event seq {seq}: "))
    return hi


@dataclass(frozen=True, slots=True)
class ArchivedColumns:
    """Archived rows as a replay's scan reads them (see :class:`sensorimotor.store.scan.Scan`)."""

    kind: I64
    stream: I64
    t: I64
    x: I64
    label: I64
    decoded: npt.NDArray[np.bool_]
    events: list[StoredEvent]


def archived_columns(
    log: SqlLog,
    lo: int,
    hi: int,
    streams: Collection[int] | None,
    names: Mapping[int, tuple[str, str]],
    labels: Mapping[int, str],
    found: tuple[Path, list[Segment]],
) -> ArchivedColumns:
    """The archived rows ``lo < seq <= hi`` as step columns and decoded events: a row is
    decoded where it is not a step event or is of a schema version whose columns do not read
    as the current one's (as the live scan decides)."""
    parts = list(archived_rows(log, lo, hi, streams=streams, found=found))
    rows = concat(parts) if parts else _empty()
    kind = rows["kind"]
    decoded = (kind > schema.STEP_KINDS_MAX) | ~np.isin(rows["v"], column_versions())
    where = np.flatnonzero(decoded)
    tuples = list(rows.take(decoded).tuples()) if len(where) else []
    events = [stored_from_row(row[:9], names, labels) for row in tuples]
    return ArchivedColumns(
        kind, rows["stream"], rows["t"], rows["x"], rows["label"], decoded, events
    )
