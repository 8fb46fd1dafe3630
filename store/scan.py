"""Read a log as numpy columns, fast: the reading half of a vectorized replay.

The step events (obs, action, reward) are most of a log.  Their plain columns are read as one
integer per row, packed by the database itself::

    packed = t * 2**sh_t + stream * 2**sh_s + label * 2**sh_l + (x + 1) * 16 + old * 8 + kind

(``old``: a row of a schema version whose columns do not read as the current one's, see
:func:`sensorimotor.store.codec.column_versions`; a version-1 action, which names no
episode, reads as a current one), so that the driver builds one small tuple per row
and numpy takes the fields apart.  The stream and label widths come from the largest ids in
the log; ``x + 1`` gets 16 bits and ``t`` what is left.  A value that does not fit is clamped
to a sentinel, and then (as for any old-version row) the scan falls back to reading plain
columns, so nothing is misread.  The other rows (run, object, phase, end, and in the fallback
also rows of the other versions, which must be upcast) are "decoded" rows:
read in full by a second query in the same seq order and turned into events.  Archived rows
(:mod:`sensorimotor.store.archive`) come first, from their segments' columns.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import warnings
from collections.abc import Callable, Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sensorimotor.store.archive import archived_columns, archived_through, covering
from sensorimotor.store.codec import column_versions
from sensorimotor.store.engine import sqlite_path
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import StoredEvent, stored_from_row
from sensorimotor.store.schema import STEP_KINDS_MAX

CHUNK = 1 << 18
"""Seq positions read per query (and per progress update)."""
X_BITS = 16
"""Width of the ``x + 1`` field of a packed row."""
MIN_T_BITS = 20

I64 = npt.NDArray[np.int64]
Progress = Callable[[int], None]
"""Called with the number of seq positions just read."""
PLAIN = ("kind", "stream", "t", "x", "label", "v")
"""The columns of the fallback read."""


@dataclass(frozen=True, slots=True)
class Scan:
    """Rows ``since < seq <= last_seq`` of a log as columns (one entry per row, seq order)."""

    kind: npt.NDArray[np.int8]
    """Store kind code (1 obs, 2 action, 3 reward, 4 run, ...)."""
    stream: npt.NDArray[np.int32]
    t: I64
    x: I64
    label: npt.NDArray[np.int32]
    decoded: npt.NDArray[np.bool_]
    """True where the row is one of :attr:`events` (to fold as an event, not a column)."""
    events: list[StoredEvent]
    """The decoded rows, in seq order."""
    streams: dict[int, tuple[str, str]]
    labels: dict[int, str]
    since: int
    last_seq: int
    packed: bool
    """Whether the packed read was used (else the plain-column fallback)."""

    def __len__(self) -> int:
        return int(self.kind.shape[0])


@dataclass(frozen=True, slots=True)
class _Layout:
    sh_l: int
    sh_s: int
    sh_t: int
    x_sentinel: int
    t_sentinel: int
    label_mask: int
    stream_mask: int

    @classmethod
    def for_log(cls, max_stream: int, max_label: int) -> _Layout | None:
        w_l = max(max_label, 1).bit_length()
        w_s = max(max_stream, 1).bit_length()
        sh_l = 4 + X_BITS
        sh_s = sh_l + w_l
        sh_t = sh_s + w_s
        w_t = 63 - sh_t
        if w_t < MIN_T_BITS:
            return None
        return cls(
            sh_l, sh_s, sh_t, (1 << X_BITS) - 1, (1 << w_t) - 1, (1 << w_l) - 1, (1 << w_s) - 1
        )

    def expression(self) -> str:
        """The packed integer of a row; ``old`` is set for a schema version outside
        :func:`~sensorimotor.store.codec.column_versions`."""
        xs, ts = self.x_sentinel, self.t_sentinel
        known = ", ".join(str(int(v)) for v in column_versions())
        return (
            f"(CASE WHEN t >= 0 AND t < {ts} THEN t ELSE {ts} END) * {1 << self.sh_t}"
            f" + stream * {1 << self.sh_s} + label * {1 << self.sh_l}"
            f" + (CASE WHEN x >= -1 AND x <= {xs - 2} THEN x + 1 ELSE {xs} END) * 16"
            f" + (CASE WHEN v IN ({known}) THEN 0 ELSE 8 END) + kind"
        )

    def unpack(self, packed: I64) -> tuple[I64, I64, I64, I64, I64] | None:
        """kind, stream, t, x and label of packed rows; None where a row is of an old
        version or holds a value that did not fit (then read plain columns)."""
        kind = packed & 7
        x_field = (packed >> 4) & self.x_sentinel
        t = packed >> self.sh_t
        if (
            bool(((packed >> 3) & 1).any())
            or bool((x_field == self.x_sentinel).any())
            or bool((t == self.t_sentinel).any())
        ):
            return None
        label = (packed >> self.sh_l) & self.label_mask
        stream = (packed >> self.sh_s) & self.stream_mask
        return kind, stream, t, x_field - 1, label


def scan_log(
    log: SqlLog,
    *,
    since: int = 0,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    streams: Collection[tuple[str, str]] | None = None,
    progress: Progress | None = None,
    allow_packed: bool = True,
    parallel: bool = True,
) -> Scan:
    """Read the rows of ``log`` with ``since < seq <= upto`` (optionally of one run / agent,
    of the (run, agent) pairs ``streams``), all in one read transaction.  ``parallel``: a
    SQLite file is read by two connections at once, each half of the windows (on a machine
    with more than one CPU)."""
    helper = _second_connection(log) if parallel else None
    with log.read_tx() as conn:
        cur = conn.connection.driver_connection.cursor()  # type: ignore[union-attr]
        try:
            last = _scalar(cur, "SELECT max(seq) FROM sct_events")
            last = last if upto is None else max(min(upto, last), since)
            names = log.stream_names(conn)
            labels = log.label_names(conn)
            wanted = log.select_streams(conn, run, agent, streams)
            through = min(archived_through(conn), last)
            archived = None
            if since < through:  # the rows up to ``through`` are in the archive
                found = covering(log, conn, since, through)
                archived = archived_columns(log, since, through, wanted, names, labels, found)
                if progress is not None:
                    progress(through - since)
            begin = max(since, through)
            stream_filter = ""
            if wanted is not None:
                stream_filter = " AND stream IN (" + (",".join(map(str, wanted)) or "NULL") + ")"
            layout = _Layout.for_log(max(names, default=0), max(labels, default=0))
            read = _READERS[log.dialect]
            columns = None
            if allow_packed and layout is not None:
                columns = _read_packed(
                    read, cur, begin, last, stream_filter, layout, progress, helper
                )
            if columns is not None:
                kind, stream, t, x, label = columns
                decoded = kind > STEP_KINDS_MAX
                condition = f"kind >= {STEP_KINDS_MAX + 1}"
            else:
                kind, stream, t, x, label, v = _read_plain(
                    read, cur, begin, last, stream_filter, progress, helper
                )
                versions = column_versions()
                decoded = (kind > STEP_KINDS_MAX) | ~np.isin(v, versions)
                known = ", ".join(map(str, versions))
                condition = f"(kind >= {STEP_KINDS_MAX + 1} OR v NOT IN ({known}))"
            where = f"seq > {int(begin)} AND seq <= {int(last)}{stream_filter} AND {condition}"
            events = _read_decoded(cur, where, names, labels)
        finally:
            cur.close()
    if len(events) != int(decoded.sum()):  # pragma: no cover - one snapshot, cannot differ
        raise LogError(f"{log.where}: the log changed while it was being read")
    if archived is not None:  # the archived rows come first
        kind = np.concatenate([archived.kind, kind])
        stream = np.concatenate([archived.stream, stream])
        t = np.concatenate([archived.t, t])
        x = np.concatenate([archived.x, x])
        label = np.concatenate([archived.label, label])
        decoded = np.concatenate([archived.decoded, decoded])
        events = archived.events + events
    return Scan(
        kind=kind.astype(np.int8),
        stream=stream.astype(np.int32),
        t=t,
        x=x,
        label=label.astype(np.int32),
        decoded=decoded,
        events=events,
        streams=names,
        labels=labels,
        since=since,
        last_seq=last,
        packed=columns is not None,
    )


def _second_connection(log: SqlLog) -> Helper | None:
    """How to open a second connection to the log's SQLite file (None: not a file, or one
    CPU)."""
    path = sqlite_path(log.engine.url) if log.dialect == "sqlite" else None
    if path is None or (os.cpu_count() or 1) < 2:
        return None
    uri = log.readonly_uri
    if uri is not None:  # read-only: no files beside the log
        return lambda: sqlite3.connect(uri, uri=True, check_same_thread=False)
    return lambda: sqlite3.connect(str(path), check_same_thread=False)


def _scalar(cur: Any, sql: str) -> int:
    cur.execute(sql)
    row = cur.fetchone()
    return int(row[0]) if row and row[0] is not None else 0


def _windows(since: int, last: int) -> list[tuple[int, int]]:
    return [(lo, min(lo + CHUNK, last)) for lo in range(since, last, CHUNK)]


Reader = Callable[[Any, Sequence[str], str], I64]
"""(cursor, integer expressions, the WHERE condition of the rows) -> the values: one row of
the array per row of the log, in seq order, one column per expression."""


def _sqlite_columns(cur: Any, columns: Sequence[str], where: str) -> I64:
    """SQLite: the values of each row in seq order, as one text of comma-separated integers
    that the database builds itself (``group_concat``, all of it inside ``sqlite3_step``:
    no Python object per row) and numpy parses.  ``NOT INDEXED`` keeps the scan to the
    rowid (seq) order, whatever index the stream filter could use; the row count read with
    the text checks that every value was parsed."""
    n = len(columns)
    value = " || ',' || ".join(f"({c})" for c in columns)
    cur.execute(
        f"SELECT count(*), group_concat(p, ',') FROM (SELECT {value} AS p "
        f"FROM sct_events NOT INDEXED WHERE {where} ORDER BY seq)"
    )
    count, text = cur.fetchone()
    if not count:
        return np.zeros((0, n), np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a value numpy cannot parse: an error, not a warning
        values = np.fromstring(text, dtype=np.int64, sep=",")
    if len(values) != count * n:  # pragma: no cover - integers in, integers out
        raise LogError(f"read {len(values)} values of {count} rows of {n} columns")
    return values.reshape(count, n)


def _postgres_columns(cur: Any, columns: Sequence[str], where: str) -> I64:
    """PostgreSQL: the values of each column as one ``bytea`` that the server builds
    (``string_agg`` of each value's 8 bytes, ``int8send``), read by numpy as big-endian
    integers: no Python object per row (a ``COPY`` hands the driver each row apart, which is
    slower than a plain read).  The rows come in the order the server scans them (for an
    append-only table, its seq order) with their seq alongside: where that is not seq order,
    numpy sorts them, so the server sorts nothing."""
    n = len(columns)
    values = ", ".join(f"string_agg(int8send(({c})::bigint), ''::bytea)" for c in columns)
    cur.execute(
        f"SELECT count(*), string_agg(int8send(seq), ''::bytea), {values} "
        f"FROM sct_events WHERE {where}"
    )
    count, *blobs = cur.fetchone()
    table = np.empty((n + 1, count), dtype=np.int64)
    for i, blob in enumerate(blobs):
        data = bytes(blob or b"")
        if len(data) != 8 * count:  # pragma: no cover - 8 bytes per value, by int8send
            raise LogError(f"read {len(data)} bytes for {count} values")
        table[i] = np.frombuffer(data, dtype=">i8")
    seq = table[0]
    if count > 1 and not bool((seq[1:] > seq[:-1]).all()):
        table = table[:, np.argsort(seq, kind="stable")]
    return np.ascontiguousarray(table[1:].T)


_READERS: dict[str, Reader] = {"sqlite": _sqlite_columns, "postgresql": _postgres_columns}


Helper = Callable[[], Any]
"""Opens a second connection to the same database (a DB-API connection), for a thread that
reads half the windows while this one reads the other half."""


def _read_windows(
    read: Reader,
    cur: Any,
    columns: Sequence[str],
    since: int,
    last: int,
    stream_filter: str,
    progress: Progress | None,
    helper: Helper | None,
) -> list[I64]:
    """The windows of ``since < seq <= last``, read in order; with a ``helper``, the later
    half on a second connection in a thread, at the same time as the first half here (the
    database works inside ``sqlite3_step``, which releases the GIL).  The second connection
    may see a newer state of the log: the rows up to ``last`` are the same in every state,
    rows being only ever appended after the last."""
    windows = _windows(since, last)

    def window(c: Any, lo: int, hi: int) -> I64:
        return read(c, columns, f"seq > {lo} AND seq <= {hi}{stream_filter}")

    half = len(windows) // 2 if helper is not None and len(windows) >= 2 else 0
    if not half:
        parts = []
        for lo, hi in windows:
            parts.append(window(cur, lo, hi))
            if progress is not None:
                progress(hi - lo)
        return parts
    assert helper is not None
    second = helper()
    try:
        later = windows[half:]
        with ThreadPoolExecutor(1, thread_name_prefix="sct-scan") as pool:
            cursor = second.cursor()
            future = pool.submit(lambda: [window(cursor, lo, hi) for lo, hi in later])
            parts = []
            for lo, hi in windows[:half]:
                parts.append(window(cur, lo, hi))
                if progress is not None:
                    progress(hi - lo)
            parts += future.result()
        if progress is not None:
            progress(sum(hi - lo for lo, hi in later))
        return parts
    finally:
        second.close()


def _read_packed(
    read: Reader,
    cur: Any,
    since: int,
    last: int,
    stream_filter: str,
    layout: _Layout,
    progress: Progress | None,
    helper: Helper | None = None,
) -> tuple[I64, I64, I64, I64, I64] | None:
    columns = [layout.expression()]
    parts = _read_windows(read, cur, columns, since, last, stream_filter, progress, helper)
    packed = np.concatenate(parts)[:, 0] if parts else np.zeros(0, np.int64)
    return layout.unpack(packed)


def _read_plain(
    read: Reader,
    cur: Any,
    since: int,
    last: int,
    stream_filter: str,
    progress: Progress | None,
    helper: Helper | None = None,
) -> tuple[I64, I64, I64, I64, I64, I64]:
    parts = _read_windows(read, cur, PLAIN, since, last, stream_filter, progress, helper)
    table = np.concatenate(parts) if parts else np.zeros((0, 6), np.int64)
    return tuple(np.ascontiguousarray(table[:, i]) for i in range(6))  # type: ignore[return-value]


def _read_decoded(
    cur: Any, where: str, streams: dict[int, tuple[str, str]], labels: dict[int, str]
) -> list[StoredEvent]:
    cur.execute(
        f"SELECT seq, stream, kind, v, t, x, label, payload, ep FROM sct_events WHERE {where} "
        "ORDER BY seq"
    )
    return [stored_from_row(row, streams, labels) for row in cur.fetchall()]


class NotPacked(Exception):
    """A streamed read met a row the packed read cannot take (another schema version, a
    value that does not fit): the caller reads the log again the ordinary way."""


class StreamScan:
    """The rows of one stream, read window by window by a thread (on a connection of its own
    from the log's engine) while the caller folds the rows already read: reading and folding
    overlap, the database's work happening without the GIL (inside ``sqlite3_step``, or in
    the PostgreSQL server while the driver waits).

    The row count, the names and the decoded rows (kinds 4-7, from the partial index) are
    read first, in the log's read transaction; the columns then fill in seq order
    (:meth:`wait`).  Only the packed read: a row it cannot take raises :class:`NotPacked`
    from :meth:`wait`."""

    def __init__(
        self,
        log: SqlLog,
        *,
        since: int,
        last: int,
        stream: tuple[str, str],
        stream_filter: str,
        layout: _Layout,
        events: list[StoredEvent],
        labels: dict[int, str],
    ) -> None:
        self.since, self.last_seq = since, last
        capacity = max(0, last - since)  # at most one row per seq
        self.rows = -1
        """The number of rows, counted by :func:`stream_scan` while the thread reads."""
        self.stream = stream
        self.events = events
        self.labels = labels
        self.kind = np.empty(capacity, dtype=np.int8)
        self.t = np.empty(capacity, dtype=np.int64)
        self.x = np.empty(capacity, dtype=np.int64)
        self.label = np.empty(capacity, dtype=np.int32)
        self.read_rows = -1
        """The rows read, once all are (-1 before)."""
        self._decoded: list[I64] = []
        """Positions of the rows of kinds 4-7 read so far, per window."""
        self._ready = 0
        self._stop = False
        self._error: BaseException | None = None
        self._done = threading.Condition()
        self._connect: Helper = log.engine.raw_connection
        self._reader = _READERS[log.dialect]
        self._filter, self._layout = stream_filter, layout
        self._where = log.where
        self._thread = threading.Thread(target=self._read, name="sct-scan", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        layout = self._layout
        expression = layout.expression()
        try:
            con = self._connect()
            try:
                cur = con.cursor()
                at = 0
                for lo, hi in _windows(self.since, self.last_seq):
                    if self._stop:
                        return
                    where = f"seq > {lo} AND seq <= {hi}{self._filter}"
                    packed = self._reader(cur, [expression], where)[:, 0]
                    n = len(packed)
                    if at + n > len(self.kind):
                        raise LogError(f"{self._where}: the log changed while it was being read")
                    columns = layout.unpack(packed)
                    if columns is None:
                        raise NotPacked
                    kind, _stream, t, x, label = columns
                    self.kind[at : at + n] = kind
                    self.t[at : at + n] = t
                    self.x[at : at + n] = x
                    self.label[at : at + n] = label
                    decoded = np.flatnonzero(kind > STEP_KINDS_MAX) + at
                    with self._done:
                        self._decoded.append(decoded)
                        at += n
                        self._ready = at
                        self._done.notify_all()
                with self._done:
                    self.read_rows = at
                    self._done.notify_all()
            finally:
                con.close()
        except BaseException as exc:  # handed to the folding thread by wait()
            with self._done:
                self._error = exc
                self._done.notify_all()

    def wait(self, rows: int) -> None:
        """Return once the first ``rows`` rows are read (raise what the reading raised)."""
        with self._done:
            while self._ready < rows and self._error is None and self.read_rows < 0:
                self._done.wait()
            if self._error is not None:
                raise self._error
            if self._ready < rows:
                raise LogError(f"{self._where}: the log changed while it was being read")

    def finish(self) -> int:
        """Wait for the thread to read the last window; the number of rows read."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self.read_rows

    def decoded_parts(self, taken: int) -> list[I64]:
        """Positions of the rows of kinds 4-7, one array per window read, from window
        ``taken`` on (the earlier ones the caller has)."""
        with self._done:
            return self._decoded[taken:]

    def close(self) -> None:
        """Stop the reading thread after its current window and wait for it."""
        self._stop = True
        self._thread.join()


def stream_scan(
    log: SqlLog,
    *,
    since: int = 0,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    streams: Collection[tuple[str, str]] | None = None,
) -> StreamScan | None:
    """A :class:`StreamScan` of the rows ``since < seq <= upto`` where there is exactly one
    stream in them to fold (one in the log, or one that ``run``/``agent``/``streams``
    selects) and the log is a SQLite file or PostgreSQL; None otherwise (read it with
    :func:`scan_log`)."""
    if log.dialect == "sqlite" and sqlite_path(log.engine.url) is None:
        return None  # in memory: one connection, not to be shared with a thread
    if log.dialect not in _READERS or (os.cpu_count() or 1) < 2:
        return None
    with log.read_tx() as conn:
        cur = conn.connection.driver_connection.cursor()  # type: ignore[union-attr]
        try:
            names = log.stream_names(conn)
            labels = log.label_names(conn)
            wanted = log.select_streams(conn, run, agent, streams)
            selected = sorted(names) if wanted is None else wanted
            layout = _Layout.for_log(max(names, default=0), max(labels, default=0))
            if len(selected) != 1 or layout is None or archived_through(conn) > since:
                return None  # (archived rows: read by scan_log)
            last = _scalar(cur, "SELECT max(seq) FROM sct_events")
            last = last if upto is None else max(min(upto, last), since)
            stream_filter = "" if wanted is None else f" AND stream = {selected[0]}"
            span = f"seq > {int(since)} AND seq <= {int(last)}{stream_filter}"
            condition = f"kind >= {STEP_KINDS_MAX + 1}"
            events = _read_decoded(cur, f"{span} AND {condition}", names, labels)
        finally:
            cur.close()
    scan = StreamScan(
        log,
        since=since,
        last=last,
        stream=names[selected[0]],
        stream_filter=stream_filter,
        layout=layout,
        events=events,
        labels=labels,
    )
    try:  # counted here while the thread reads (a count is a scan of its own on PostgreSQL)
        with log.read_tx() as conn:
            scan.rows = int(
                conn.exec_driver_sql(f"SELECT count(*) FROM sct_events WHERE {span}").scalar() or 0
            )
    except BaseException:
        scan.close()
        raise
    return scan
