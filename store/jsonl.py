"""JSON Lines import and export: one event per line, exactly the contract's field names.

Export writes ``event_to_dict`` of every event in seq order (compact JSON).  Import reads and
validates every line first (``event_from_dict``: ``v`` may be left out, older versions are
upcast, newer ones refused), naming the line of the first bad one; then every event goes
through the fold's rule after the streams already in the log (:class:`~store.checked.CheckedLog`):
an event out of order (a swapped or shuffled file) refuses the whole file, naming its line and
why.  Only then are the new events appended, in one transaction: a failed import applies
nothing.  Events already in the log are skipped, so importing a file twice, or a longer export
of the same runs, only adds what is new.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from sct_model.events import Event, EventError, event_from_dict, event_to_dict
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.recorder import Recorder, StoredEvent


@dataclass(frozen=True, slots=True)
class ImportReport:
    lines: int
    events: int
    stored: int
    duplicates: int
    last_seq: int


def parse_lines(lines: Iterable[str], source: str = "<input>") -> Iterator[Event]:
    """Events of JSON Lines text; :class:`LogError` names ``source:line`` of a bad line.
    Blank lines are skipped."""
    for _number, event in numbered_events(lines, source):
        yield event


def numbered_events(lines: Iterable[str], source: str = "<input>") -> Iterator[tuple[int, Event]]:
    """(line number, event) of JSON Lines text, as :func:`parse_lines` reads it."""
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise LogError(f"{source}:{number}: not JSON ({exc})") from None
        try:
            yield number, event_from_dict(data)
        except EventError as exc:
            raise LogError(f"{source}:{number}: {exc}") from None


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
        raise LogError(f"{p}: not UTF-8 text ({exc})") from None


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


def dumps(event: Event) -> str:
    """One JSON Lines line (without the newline) for ``event``."""
    return json.dumps(event_to_dict(event), separators=(",", ":"), allow_nan=False)


def write_jsonl(events: Iterable[StoredEvent | Event], out: TextIO) -> int:
    """Write events as JSON Lines; the number written."""
    n = 0
    for item in events:
        event = item.event if isinstance(item, StoredEvent) else item
        out.write(dumps(event))
        out.write("\n")
        n += 1
    return n


def export_jsonl(
    recorder: Recorder,
    out: TextIO,
    *,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
) -> int:
    """Write the log's events (seq order; optionally a prefix, one run / agent) as JSON
    Lines to ``out``; the number written."""
    return write_jsonl(recorder.read(0, upto, run=run, agent=agent), out)
