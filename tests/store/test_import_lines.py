"""Import reads each line once and fast (msgspec, and the event class straight away for a
line with the fields of one already taken), and still names every bad line as before."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, event_from_dict
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import read_lines

RUN = {
    "kind": "run",
    "run": "r",
    "agent": "a",
    "world": "w",
    "n_actions": 2,
    "n_sensors": 2,
    "histories": [1],
    "seed": 0,
}


def obs(t: int, s: int = 1, **more: object) -> str:
    return json.dumps({"kind": "obs", "run": "r", "agent": "a", "v": 2, "t": t, "s": s, **more})


def lines_of(tmp_path: Path, lines: list[str], newline: str = "\n") -> Path:
    path = tmp_path / "in.jsonl"
    path.write_bytes(newline.join(lines).encode() + newline.encode())
    return path


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (obs(5, -1), r":5: obs event: field 's' is -1"),  # the shape of lines 2-4
        (obs(5, 1, object=""), r":5: obs event: field 'object'"),
        (obs(5, 1, t2=3), r":5: obs event: unknown field\(s\) \['t2'\]"),
        (obs(5, 2**63), r":5: the integer 9223372036854775808 is out of range"),
        (obs(5, -(2**63) - 1), r":5: the integer -9223372036854775809 is out of range"),
        ('{"kind":"obs","run":"r","agent":"a","t":5,"s":1,"raw":[NaN]}', r":5: obs event: .*raw"),
        ("[1]", r":5: an event must be an object"),
        ('"obs"', r":5: an event must be an object"),
        ('{"kind":"obs",', r":5: not JSON"),
    ],
)
def test_a_bad_line_after_good_ones_of_its_shape_is_named(
    tmp_path: Path, bad: str, message: str
) -> None:
    path = lines_of(tmp_path, [json.dumps(RUN), obs(0), obs(1), obs(2), bad, obs(3)])
    with pytest.raises(LogError, match=str(path) + message):
        read_lines(path)


def test_the_events_are_those_event_from_dict_makes(tmp_path: Path) -> None:
    """Fields in any order, versions 1 and 2, an export's position fields, blank lines,
    CRLF line ends, a long number in a string (not an integer out of range)."""
    rows = [
        json.dumps(RUN),
        obs(0),
        json.dumps(
            {"seq": 3, "at_ms": 9, "kind": "action", "run": "r", "agent": "a", "t": 0, "a": 1}
        ),
        json.dumps({"kind": "action", "v": 1, "run": "r", "agent": "a", "t": 0, "a": 1}),
        "",
        json.dumps({"s": 0, "t": 1, "agent": "a", "run": "r", "kind": "obs", "object": "1" * 30}),
        obs(2, 0, mask=[True, False]),
    ]
    path = lines_of(tmp_path, rows, newline="\r\n")
    numbered, count = read_lines(path)
    assert count == len(rows)
    want = []
    for number, row in enumerate(rows, start=1):
        if row:
            data = json.loads(row)
            data.pop("seq", None)
            data.pop("at_ms", None)
            want.append((number, event_from_dict(data)))
    assert numbered == want
    assert isinstance(numbered[2][1], ActionEvent) and numbered[3][1].v == 2  # upcast


def test_not_utf8_and_other_files_are_named(tmp_path: Path) -> None:
    path = tmp_path / "in.jsonl"
    path.write_bytes(b'{"kind":"obs"}\n\xff\xfe\n')
    with pytest.raises(LogError, match="not UTF-8 text"):
        read_lines(path)
    path.write_bytes(b"SQLite format 3\x00" + b"\xff" * 100)
    with pytest.raises(LogError, match="a SQLite database, not JSON Lines"):
        read_lines(path)
    with pytest.raises(LogError, match="no such file"):
        read_lines(tmp_path / "absent.jsonl")
