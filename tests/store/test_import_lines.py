"""Import reads each line once and fast (msgspec: a plain line straight into columns, any
other into its event class), and still names every bad line as before: ``read_columns`` (what
an import reads) gives the events and line numbers ``read_lines`` gives, or its error."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import ActionEvent, event_from_dict
from sensorimotor.store.errors import LogError
from sensorimotor.store.eventcolumns import EventColumns
from sensorimotor.store.jsonl import read_columns, read_lines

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
@pytest.mark.parametrize("read", [read_lines, read_columns])
def test_a_bad_line_after_good_ones_of_its_shape_is_named(
    tmp_path: Path, bad: str, message: str, read: Callable[[Path], object]
) -> None:
    path = lines_of(tmp_path, [json.dumps(RUN), obs(0), obs(1), obs(2), bad, obs(3)])
    with pytest.raises(LogError, match=str(path) + message):
        read(path)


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
    assert outcome(read_columns, path) == outcome(read_lines, path)


@pytest.mark.parametrize("read", [read_lines, read_columns])
def test_not_utf8_and_other_files_are_named(tmp_path: Path, read: Callable[[Path], object]) -> None:
    path = tmp_path / "in.jsonl"
    path.write_bytes(b'{"kind":"obs"}\n\xff\xfe\n')
    with pytest.raises(LogError, match="not UTF-8 text"):
        read(path)
    path.write_bytes(b"SQLite format 3\x00" + b"\xff" * 100)
    with pytest.raises(LogError, match="a SQLite database, not JSON Lines"):
        read(path)
    with pytest.raises(LogError, match="no such file"):
        read(tmp_path / "absent.jsonl")


def outcome(read: Callable[[Path], Any], path: Path) -> object:
    """What ``read`` makes of ``path``: (line, event) pairs and the line count, or the
    error it raises."""
    try:
        got = read(path)
    except LogError as exc:
        return str(exc)
    found, count = got
    if isinstance(found, EventColumns):
        return list(zip(found.lines.tolist(), found.to_list(), strict=True)), count
    return found, count


PLAIN = [
    {"kind": "obs", "run": "r", "agent": "a", "t": 1, "s": 1},
    {"kind": "obs", "run": "r", "agent": "a", "v": 2, "t": 0, "s": 0, "object": "can"},
    {"kind": "action", "run": "r", "agent": "a", "t": 1, "a": 1, "mode": "reward"},
    {"kind": "action", "run": "r", "agent": "a", "v": 2, "t": 1, "a": 0, "episode": 2},
    {"kind": "reward", "run": "r", "agent": "a", "t": 1, "value": -1},
    {"kind": "object", "run": "r", "agent": "a", "t": 0, "label": None},
    {"kind": "phase", "run": "r", "agent": "a", "t": 0, "phase": "learn"},
    {"kind": "end", "run": "r", "agent": "a"},
    RUN,
]
"""Lines of every kind; the property below changes their fields."""
ODD = [
    -1,
    0,
    1,
    2,
    2**63,
    -(2**63) - 1,
    2**62,
    1.5,
    1.0,
    True,
    None,
    "",
    "x",
    "a/b",
    "a b",
    "\u0000",
    "\ud800",
    "é" * 201,
    [],
    {},
    [True],
    [0.5, None],
]
"""Values a field is set to: of every JSON type, in range and not, good text and bad."""


@st.composite
def a_file(draw: st.DrawFn) -> list[str]:
    out = []
    for _ in range(draw(st.integers(1, 12))):
        data = dict(draw(st.sampled_from(PLAIN)))
        for _ in range(draw(st.integers(0, 2))):
            how = draw(st.sampled_from(("set", "set", "drop", "add", "position")))
            if how == "set":
                data[draw(st.sampled_from(sorted(data)))] = draw(st.sampled_from(ODD))
            elif how == "drop" and data:
                del data[draw(st.sampled_from(sorted(data)))]
            elif how == "add":
                name = draw(st.sampled_from(("raw", "mask", "v", "episode", "s", "x", "label")))
                data[name] = draw(st.sampled_from(ODD))
            else:
                data[draw(st.sampled_from(("seq", "at_ms")))] = draw(st.sampled_from(ODD))
        escaped = draw(st.booleans()) or "\\ud800" in json.dumps(data)  # (no UTF-8 for it)
        line = json.dumps(data, ensure_ascii=escaped)
        out.append(draw(st.sampled_from((line, line, line, "", " ", line[:-1], f" {line}"))))
    return out


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(a_file(), st.sampled_from(("\n", "\r\n", "\r")))
def test_columns_read_what_the_lines_read(tmp_path: Path, rows: list[str], newline: str) -> None:
    """Random lines of every kind with fields changed, dropped, added: the same events at
    the same lines, or the same error naming the same line."""
    path = lines_of(tmp_path, rows, newline=newline)
    assert outcome(read_columns, path) == outcome(read_lines, path)
