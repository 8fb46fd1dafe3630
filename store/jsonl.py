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

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from sct_model.events import Event, EventError, event_from_dict
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.eventjson import encode_event
from sensorimotor.store.recorder import Recorder, StoredEvent

if TYPE_CHECKING:
    from sensorimotor.store.logslice import LogSlice, TimedEvent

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


def numbered_events(lines: Iterable[str], source: str = "<input>") -> Iterator[tuple[int, Event]]:
    """(line number, event) of JSON Lines text, blank lines skipped; :class:`LogError`
    names ``source:line`` of a bad line."""
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise LogError(f"{source}:{number}: not JSON ({exc})") from None
        big = _out_of_range(data)
        if big is not None:
            raise LogError(
                f"{source}:{number}: the integer {big} is out of range; allowed: "
                f"{INT64_MIN}..{INT64_MAX} (the log stores 64-bit integers)"
            )
        if isinstance(data, dict):  # an export's position fields are not the event's
            for name in POSITION_FIELDS:
                data.pop(name, None)
        try:
            yield number, event_from_dict(data)
        except EventError as exc:
            raise LogError(f"{source}:{number}: {exc}") from None


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def _out_of_range(value: object) -> int | None:
    """The first integer in ``value`` (a JSON value) that does not fit 64 bits, else None."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value if not INT64_MIN <= value <= INT64_MAX else None
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
    for item in items:
        found = _out_of_range(item)
        if found is not None:
            return found
    return None


def read_jsonl(path: str | Path) -> list[Event]:
    """All events of a JSON Lines file (validated; nothing is stored)."""
    return [event for _line, event in read_numbered(path)]


def read_numbered(path: str | Path) -> list[tuple[int, Event]]:
    """(line number, event) of every event of a JSON Lines file (validated)."""
    p = Path(path)
    try:
        with p.open(encoding="utf-8") as fh:
            return list(numbered_events(fh, str(p)))
    except FileNotFoundError:
        raise LogError(f"{p}: no such file") from None
    except UnicodeDecodeError as exc:
        with p.open("rb") as fh:
            head = fh.read(8)
        if head.startswith(MCAP_MAGIC) or head.startswith(SQLITE_MAGIC[:8]):
            what = "an MCAP file" if head.startswith(MCAP_MAGIC) else "a SQLite database"
            raise LogError(
                f"{p}: {what}, not JSON Lines; import reads what `sct log export --format "
                "jsonl` writes (a log is opened with --db)"
            ) from None
        raise LogError(f"{p}: not UTF-8 text ({exc})") from None


MCAP_MAGIC = b"\x89MCAP"
SQLITE_MAGIC = b"SQLite format 3\x00"


def import_jsonl(recorder: Recorder, path: str | Path) -> ImportReport:
    """Validate every line of ``path``, check every event with the fold after the log's
    streams, then append the new ones in one transaction (module docstring).  A bad line or
    a refused event raises :class:`LogError` naming ``path:line`` and stores nothing."""
    p = Path(path)
    numbered = read_numbered(p)
    with p.open(encoding="utf-8") as fh:
        lines = sum(1 for _ in fh)
    events = [event for _line, event in numbered]
    checked = recorder if isinstance(recorder, CheckedLog) else CheckedLog(recorder)
    try:
        receipt = checked.append(events)
    except Refused as exc:
        line = numbered[exc.index][0]
        raise LogError(
            f"{p}:{line}: {exc.event.kind} event refused: {exc.reason}; nothing imported "
            "(the events of a stream must come in the order the fold takes them)"
        ) from None
    return ImportReport(lines, len(events), receipt.stored, receipt.duplicates, receipt.last_seq)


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
    from sensorimotor.store.logslice import LogSlice, read_slice

    if part is None:
        part = LogSlice(run=run, agent=agent, last_seq=upto)
    if isinstance(recorder, SqlLog):
        return write_jsonl(read_slice(recorder, part), out, progress=progress)
    if part.since_ms is not None or part.until_ms is not None:
        raise LogError("time filters need an SQL log (this recorder keeps no commit times)")
    since = max((part.first_seq or 1) - 1, 0)
    stored = recorder.read(since, part.last_seq, run=part.run, agent=part.agent)
    kinds = part.kinds
    return write_jsonl(
        (s for s in stored if kinds is None or s.event.kind in kinds), out, progress=progress
    )
