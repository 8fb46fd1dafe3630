"""JSON Lines import and export: one event per line, exactly the contract's field names.

Export writes ``event_to_dict`` of every event in seq order (compact JSON), each line led by the
event's place in the log: ``seq`` and ``at_ms`` (its wall-clock commit time, unix milliseconds;
:data:`POSITION_FIELDS`), which import ignores.  Import reads and validates every line first
(``event_from_dict``: ``v`` may be left out, older versions are upcast, newer ones refused),
naming the line of the first bad one; then every event goes through the fold's rule after the
streams already in the log (:class:`~sensorimotor.store.checked.CheckedLog`): an event out of
order (a swapped or shuffled file) refuses the whole file, naming its line and why.  Only then
are the new events appended, in one transaction: a failed import applies nothing.  Events
already in the log are skipped, so importing a file twice, or a longer export of the same runs,
only adds what is new.
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO, cast

import msgspec

from sct_model.events import SCHEMA_VERSION, Event, EventError, event_from_dict
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.eventcolumns import INT64_MAX, INT64_MIN, EventColumns, parse_columns
from sensorimotor.store.eventjson import RowLines, encode_event
from sensorimotor.store.recorder import Recorder, StoredEvent

if TYPE_CHECKING:
    from sensorimotor.store.logslice import LogSlice, Page, TimedEvent

POSITION_FIELDS = ("seq", "at_ms")
"""Fields an export puts before an event's own: where it is in the log and when it was
committed (unix ms).  They are not part of the event; import skips them."""


@dataclass(frozen=True, slots=True)
class ImportReport:
    lines: int
    events: int
    stored: int
    duplicates: int
    last_seq: int


def numbered_events(
    lines: Iterable[str], source: str = "<input>", *, wide: bool = True
) -> Iterator[tuple[int, Event]]:
    """(line number, event) of JSON Lines text, blank lines skipped; :class:`LogError`
    names ``source:line`` of a bad line.  ``wide=False``: the text holds no run of 19 digits,
    so no integer in it can be out of the 64-bit range (its check is skipped)."""
    reader = LineReader(source, wide=wide)
    for number, line in enumerate(lines, start=1):
        event = reader.event(number, line)
        if event is not None:
            yield number, event


class LineReader:
    """Reads one line at a time into its event (validated)."""

    def __init__(self, source: str, *, wide: bool = True) -> None:
        self.source = source
        self.wide = wide
        self._shapes: dict[tuple[str, ...], type[Event]] = {}

    def event(self, number: int, line: str) -> Event | None:
        """The event of line ``number`` (None: a blank line); :class:`LogError` names
        ``source:number`` and the fault of a bad one."""
        source = self.source
        try:  # msgspec parses what json does, faster; what it refuses json says why
            data = _DECODER.decode(line)
        except (msgspec.DecodeError, UnicodeEncodeError):
            text = line.strip()
            if not text:
                return None
            try:
                data = json.loads(text)
            except ValueError as exc:
                raise LogError(f"{source}:{number}: not JSON ({exc})") from None
        if self.wide:
            big = _out_of_range(data)
            if big is not None:
                raise LogError(
                    f"{source}:{number}: the integer {big} is out of range; allowed: "
                    f"{INT64_MIN}..{INT64_MAX} (the log stores 64-bit integers)"
                )
        if type(data) is not dict:
            raise LogError(f"{source}:{number}: {_not_an_event(data)}")
        for name in POSITION_FIELDS:  # an export's position fields are not the event's
            data.pop(name, None)
        # the fast way for a line of the fields (and kind, and version) of one that
        # event_from_dict took: its class takes the fields and checks their values
        current = SCHEMA_VERSION
        v = data.get("v", current)
        shape = (str(data.get("kind")), *data)
        cls = self._shapes.get(shape) if type(v) is int and v == current else None
        try:
            if cls is not None:
                del data["kind"]
                return cls(**data)
            event = event_from_dict(data)
        except EventError as exc:
            raise LogError(f"{source}:{number}: {exc}") from None
        if type(v) is int and v == current:
            self._shapes[shape] = type(event)
        return event


def _not_an_event(data: object) -> str:
    """What event_from_dict says of a JSON value that is not an object."""
    try:
        event_from_dict(data)  # type: ignore[arg-type]
    except EventError as exc:
        return str(exc)
    raise AssertionError("an event from a value that is not an object")  # pragma: no cover


_WIDE = re.compile(r"[0-9]{19}")
"""19 digits in a row: the least an integer outside the 64-bit range needs."""
_DECODER = msgspec.json.Decoder()


def _out_of_range(value: object) -> int | None:
    """The first integer in ``value`` (a JSON value) that does not fit 64 bits, else None."""
    kind = type(value)
    if kind is int:
        number = cast("int", value)
        return number if not INT64_MIN <= number <= INT64_MAX else None
    if kind is dict:
        items: Iterable[object] = value.values()  # type: ignore[attr-defined]
    elif kind is list:
        items = value  # type: ignore[assignment]
    else:
        return None
    for item in items:
        if type(item) is int:
            if not INT64_MIN <= item <= INT64_MAX:
                return item
        elif type(item) is dict or type(item) is list:
            found = _out_of_range(item)
            if found is not None:
                return found
    return None


def read_jsonl(path: str | Path) -> list[Event]:
    """All events of a JSON Lines file (validated; nothing is stored)."""
    return [event for _line, event in read_numbered(path)]


def read_numbered(path: str | Path) -> list[tuple[int, Event]]:
    """(line number, event) of every event of a JSON Lines file (validated)."""
    return read_lines(path)[0]


def read_lines(path: str | Path) -> tuple[list[tuple[int, Event]], int]:
    """(line number, event) of every event of a JSON Lines file (validated), and the
    number of lines it has."""
    p = Path(path)
    text = _file_bytes(p).decode()
    wide = _WIDE.search(text) is not None
    lines = io.StringIO(text, newline=None).readlines()  # the lines a text file reads as
    del text
    return list(numbered_events(lines, str(p), wide=wide)), len(lines)


def read_columns(path: str | Path) -> tuple[EventColumns, int]:
    """The events of a JSON Lines file (validated; those of plain lines as columns,
    :mod:`~sensorimotor.store.eventcolumns`), and the number of lines it has.  A bad line
    raises :class:`LogError` naming it, as :func:`read_lines` does."""
    p = Path(path)
    lines = _file_bytes(p).splitlines()  # at the line breaks a text file reads (\n, \r\n, \r)
    reader = LineReader(str(p))
    return parse_columns(lines, lambda i: reader.event(i + 1, lines[i].decode())), len(lines)


def _file_bytes(p: Path) -> bytes:
    """The bytes of the file ``p``, which must be UTF-8 text (:class:`LogError` says what
    it is where it is not)."""
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{p}: no such file") from None
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        head = data[:8]
        if head.startswith(MCAP_MAGIC) or head.startswith(SQLITE_MAGIC[:8]):
            what = "an MCAP file" if head.startswith(MCAP_MAGIC) else "a SQLite database"
            raise LogError(
                f"{p}: {what}, not JSON Lines; import reads what `sct log export --format "
                "jsonl` writes (a log is opened with --db)"
            ) from None
        raise LogError(f"{p}: not UTF-8 text ({exc})") from None
    return data


MCAP_MAGIC = b"\x89MCAP"
SQLITE_MAGIC = b"SQLite format 3\x00"


def import_jsonl(recorder: Recorder, path: str | Path) -> ImportReport:
    """Validate every line of ``path``, check every event with the fold after the log's
    streams, then append the new ones in one transaction (module docstring).  A bad line or
    a refused event raises :class:`LogError` naming ``path:line`` and stores nothing."""
    batch, lines = read_columns(path)
    return import_columns(recorder, batch, path, lines)


def import_columns(
    recorder: Recorder,
    batch: EventColumns,
    path: str | Path,
    lines: int,
    *,
    check_only: bool = False,
) -> ImportReport:
    """:func:`import_jsonl` of the events ``batch`` (:func:`read_columns` of ``path``,
    which has ``lines`` lines).  ``check_only``: check them after the recorder's streams,
    store nothing (the report counts none stored)."""
    checked = recorder if isinstance(recorder, CheckedLog) else CheckedLog(recorder)
    n = len(batch)
    try:
        if check_only:
            fresh = checked.admit_columns(batch)
            checked.undo()
            return ImportReport(lines, n, 0, n - int(fresh.sum()), 0)
        receipt = checked.append_columns(batch)
    except Refused as exc:
        line = int(batch.lines[exc.index])
        raise LogError(
            f"{path}:{line}: {exc.event.kind} event refused: {exc.reason}; nothing imported "
            "(the events of a stream must come in the order the fold takes them)"
        ) from None
    return ImportReport(lines, n, receipt.stored, receipt.duplicates, receipt.last_seq)


def dumps(event: Event, *, seq: int | None = None, at_ms: int | None = None) -> str:
    """One JSON Lines line (without the newline) for ``event``, led by ``seq`` and ``at_ms``
    where given."""
    return encode_event(event, seq, at_ms).decode()


Progress = Callable[[int], None]
"""Called with the number of events written since the last call."""
BATCH = 4096
"""Lines joined into one write (and events between two progress calls)."""


def write_jsonl(
    events: Iterable[TimedEvent | StoredEvent | Event],
    out: TextIO,
    *,
    progress: Progress | None = None,
) -> int:
    """Write events as JSON Lines (with ``seq``, and ``at_ms``, where they have them); the
    number written.  ``progress`` is called with the number of events written since its last
    call (every few thousand, and at the end)."""
    n = 0
    lines: list[bytes] = []
    for item in events:
        if isinstance(item, Event):
            lines.append(encode_event(item))
        else:
            lines.append(encode_event(item.event, item.seq, getattr(item, "at_ms", None)))
        if len(lines) >= BATCH:
            n += _flush(lines, out, progress)
    if lines:
        n += _flush(lines, out, progress)
    return n


def _flush(lines: list[bytes], out: TextIO, progress: Progress | None) -> int:
    lines.append(b"")  # the last line's newline
    out.write(b"\n".join(lines).decode())
    n = len(lines) - 1
    lines.clear()
    if progress is not None:
        progress(n)
    return n


def export_jsonl(
    recorder: Recorder,
    out: TextIO,
    *,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    part: LogSlice | None = None,
    progress: Progress | None = None,
) -> int:
    """Write the log's events (seq order; optionally a prefix, one run / agent, or any
    :class:`~sensorimotor.store.logslice.LogSlice`) as JSON Lines to ``out``; the number
    written.  From an SQL log each line has ``seq`` and ``at_ms``; from another recorder ``seq``
    only.  ``progress``: as for :func:`write_jsonl`."""
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.logslice import LogSlice, read_pages

    if part is None:
        part = LogSlice(run=run, agent=agent, last_seq=upto)
    if isinstance(recorder, SqlLog):
        return write_pages(read_pages(recorder, part), out, progress=progress)
    if part.since_ms is not None or part.until_ms is not None:
        raise LogError("time filters need an SQL log (this recorder keeps no commit times)")
    since = max((part.first_seq or 1) - 1, 0)
    stored = recorder.read(since, part.last_seq, run=part.run, agent=part.agent)
    kinds = part.kinds
    return write_jsonl(
        (s for s in stored if kinds is None or s.event.kind in kinds), out, progress=progress
    )


def write_pages(
    pages: Iterable[Page],
    out: TextIO,
    *,
    progress: Progress | None = None,
    at_seq: Callable[[int], None] | None = None,
) -> int:
    """Write the rows of ``pages`` (:func:`~sensorimotor.store.logslice.read_pages`) as JSON
    Lines, each line what :func:`write_jsonl` writes for its event (from the row's columns
    where it can: :class:`~sensorimotor.store.eventjson.RowLines`); the number written.
    ``progress`` as for :func:`write_jsonl`; ``at_seq`` is told the seq of the last row
    written after each page."""
    rows = RowLines()
    n = 0
    for page in pages:
        lines = rows.lines(page.rows, page.streams, page.labels)
        for start in range(0, len(lines), BATCH):
            n += _flush(lines[start : start + BATCH], out, progress)
        if at_seq is not None and page.rows:
            at_seq(int(page.rows[-1][0]))
    return n
