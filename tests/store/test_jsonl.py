"""JSON Lines export and import: contract field names, round trips, line numbers, and
imports that are all or nothing."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from sct_model.events import EVENT_TYPES
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import POSITION_FIELDS, export_jsonl, import_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import now_ms
from tests.store.test_recorder_contract import every_kind
from tests.synthetic import walk_events

COMMON = {"kind", "run", "agent", "v"}


def untimed(text: str) -> list[dict[str, object]]:
    """The lines of an export without their commit times."""
    return [{k: v for k, v in json.loads(x).items() if k != "at_ms"} for x in text.splitlines()]


def test_export_uses_exactly_the_contract_field_names(tmp_path: Path) -> None:
    before = now_ms()
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(every_kind())
        out = io.StringIO()
        assert export_jsonl(log, out) == len(every_kind())
    for seq, line in enumerate(out.getvalue().splitlines(), start=1):
        data = json.loads(line)
        assert list(data)[:2] == list(POSITION_FIELDS)  # where the event is, then the event
        assert data.pop("seq") == seq and before <= data.pop("at_ms") <= now_ms()
        allowed = {f for f in EVENT_TYPES[data["kind"]].__dataclass_fields__} | COMMON
        assert set(data) <= allowed, data
        assert set(data) >= COMMON
    first = json.loads(out.getvalue().splitlines()[3])
    del first["seq"], first["at_ms"]
    assert first == {
        "kind": "obs",
        "run": "r1",
        "agent": "a1",
        "v": 2,
        "t": 0,
        "s": 2,
        "object": "cup",
        "raw": [0.25, None, 3.0],
    }


def test_round_trip_through_a_file(sql_db: str, tmp_path: Path) -> None:
    events = list(walk_events(120, episode=30, label_obs=True)) + every_kind()
    with SqlLog.open(sql_db) as log:
        log.append(events)
        path = tmp_path / "out.jsonl"
        with path.open("w") as fh:
            export_jsonl(log, fh)
    with SqlLog.open(str(tmp_path / "copy.db")) as copy:
        report = import_jsonl(copy, path)
        assert (report.events, report.stored, report.duplicates) == (len(events), len(events), 0)
        assert [s.event for s in copy.read()] == events
        again = import_jsonl(copy, path)  # importing twice adds nothing
        assert (again.stored, again.duplicates) == (0, len(events))
        out = io.StringIO()
        export_jsonl(copy, out)
    # the same events in the same places; the commit times are the copy's own
    assert untimed(out.getvalue()) == untimed(path.read_text())


def test_version_may_be_left_out(tmp_path: Path) -> None:
    path = tmp_path / "in.jsonl"
    path.write_text(
        '{"kind":"run","run":"r","agent":"a","world":"w","n_actions":2,"n_sensors":2,'
        '"histories":[1],"seed":0}\n\n{"kind":"obs","run":"r","agent":"a","t":0,"s":1}\n'
    )
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        report = import_jsonl(log, path)
        assert report.stored == 2 and report.lines == 3
        assert [s.event.v for s in log.read()] == [2, 2]


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ('{"kind":"obs","run":"r","agent":"a","t":1,"s":', ":3: not JSON"),
        (
            '{"kind":"obs","run":"r","agent":"a","t":1}',
            r":3: obs event: missing field\(s\) \['s'\]",
        ),
        ('{"kind":"obs","run":"r","agent":"a","t":1,"s":-4}', ":3: obs event: field 's'"),
        ('{"kind":"dance","run":"r","agent":"a"}', ":3: event field 'kind'"),
        ('{"kind":"obs","run":"r","agent":"a","t":1,"s":1,"v":9}', ":3: .*newer"),
    ],
)
def test_a_bad_line_is_named_and_nothing_is_imported(
    tmp_path: Path, bad: str, message: str
) -> None:
    good = [json.dumps({"kind": "obs", "run": "r", "agent": "a", "t": t, "s": 1}) for t in (0, 1)]
    path = tmp_path / "in.jsonl"
    path.write_text("\n".join([*good, bad, *good]) + "\n")
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(every_kind())
        before = log.last_seq()
        with pytest.raises(LogError, match=str(path) + message):
            import_jsonl(log, path)
        assert log.last_seq() == before
