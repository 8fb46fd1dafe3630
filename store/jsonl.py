"""JSON Lines import and export: one event per line, exactly the contract's field names.

Export writes ``event_to_dict`` of every event in seq order (compact JSON).  Import reads and
validates every line first (``event_from_dict``: ``v`` may be left out, older versions are
upcast, newer ones refused), naming the line of the first bad one, and then appends all events
in one transaction: a failed import applies nothing.  Events already in the log are skipped
(the idempotency key), so importing a file twice, or a longer export of the same runs, only adds
what is new.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from sct_model.events import Event, EventError, event_from_dict, event_to_dict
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
        try:
            yield event_from_dict(data)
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
    p = Path(path)
    try:
        with p.open(encoding="utf-8") as fh:
            return list(parse_lines(fh, str(p)))
    except FileNotFoundError:
        raise LogError(f"{p}: no such file") from None
    except UnicodeDecodeError as exc:
        raise LogError(f"{p}: not UTF-8 text ({exc})") from None


def import_jsonl(recorder: Recorder, path: str | Path) -> ImportReport:
    """Validate every line of ``path``, then append all its events in one transaction."""
    p = Path(path)
    events = read_jsonl(p)
    with p.open(encoding="utf-8") as fh:
        lines = sum(1 for _ in fh)
    receipt = recorder.append(events)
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
