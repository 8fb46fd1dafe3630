"""Event types: validation, the JSON field names, schema versions."""

from __future__ import annotations

import pytest

from sct_model.events import (
    SCHEMA_VERSION,
    EventError,
    ObsEvent,
    RewardEvent,
    RunEvent,
    event_from_dict,
    event_to_dict,
    upcast,
)

RUN = {
    "kind": "run",
    "run": "r1",
    "agent": "ev3",
    "world": "pusher",
    "n_actions": 8,
    "n_sensors": 5,
    "histories": [1, 2, 3],
    "seed": 7,
    "config": {"strategy": "schema"},
}


def test_round_trip_keeps_the_contract_field_names() -> None:
    samples = [
        RUN,
        {
            "kind": "obs",
            "run": "r1",
            "agent": "ev3",
            "t": 0,
            "s": 3,
            "object": "can",
            "raw": [0.5, None, 1.25],
        },
        {"kind": "action", "run": "r1", "agent": "ev3", "t": 0, "a": 5, "mode": "explore"},
        {"kind": "reward", "run": "r1", "agent": "ev3", "t": 0, "value": -1},
        {"kind": "object", "run": "r1", "agent": "ev3", "t": 4, "label": "box"},
        {"kind": "phase", "run": "r1", "agent": "ev3", "t": 9, "phase": "exploit"},
        {"kind": "end", "run": "r1", "agent": "ev3"},
    ]
    for d in samples:
        e = event_from_dict(d)
        assert event_to_dict(e) == {**d, "v": SCHEMA_VERSION}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"kind": "obs", "run": "r", "agent": "a", "t": 0}, r"missing field\(s\) \['s'\]"),
        ({"kind": "obs", "run": "r", "agent": "a", "t": -1, "s": 0}, "'t' is -1"),
        ({"kind": "obs", "run": "r", "agent": "a", "t": "3", "s": 0}, "'t' is '3'"),
        ({"kind": "obs", "run": "r", "agent": "a", "t": True, "s": 0}, "'t' is True"),
        ({"kind": "reward", "run": "r", "agent": "a", "t": 0, "value": 0}, r"\+1 \(reward\)"),
        ({"kind": "sound", "run": "r", "agent": "a"}, "allowed: run, obs"),
        ({"kind": "obs", "run": "", "agent": "a", "t": 0, "s": 0}, "'run' is ''"),
        ({"kind": "obs", "run": "r", "agent": "a/b", "t": 0, "s": 0}, "'agent' is 'a/b'"),
        ({"kind": "obs", "run": "r", "agent": "a", "t": 0, "s": 0, "colour": 1}, "unknown field"),
        ({**RUN, "histories": [1, 0]}, "histories"),
        ({**RUN, "histories": []}, "histories"),
        ({**RUN, "n_actions": 0}, "n_actions"),
        ({"kind": "phase", "run": "r", "agent": "a", "t": 0}, "both are null"),
        ({"kind": "obs", "run": "r", "agent": "a", "t": 0, "s": 0, "raw": ["x"]}, "raw"),
        ("obs", "must be an object"),
    ],
)
def test_bad_events_name_what_is_wrong(data: object, message: str) -> None:
    with pytest.raises(EventError, match=message):
        event_from_dict(data)  # type: ignore[arg-type]


def test_newer_schema_versions_are_refused_and_older_ones_upcast() -> None:
    with pytest.raises(EventError, match="newer than this sct understands"):
        event_from_dict({"kind": "end", "run": "r", "agent": "a", "v": SCHEMA_VERSION + 1})
    with pytest.raises(EventError, match="newer"):
        RewardEvent(run="r", agent="a", t=0, value=1, v=SCHEMA_VERSION + 1)

    # the upcast chain, with a hypothetical version 2 that renamed "s" to "reading"
    def v1_to_v2(d: dict[str, object]) -> dict[str, object]:
        d["reading"] = d.pop("s")
        return d

    old = {"kind": "obs", "run": "r", "agent": "a", "t": 2, "s": 4, "v": 1}
    new = upcast(dict(old), {1: v1_to_v2}, current=2)
    assert new["v"] == 2 and new["reading"] == 4 and "s" not in new
    with pytest.raises(EventError, match="no upcaster from schema version 1 to 2"):
        upcast(dict(old), {}, current=2)
    with pytest.raises(EventError, match="schema version >= 1"):
        upcast({**old, "v": 0})
    assert upcast(dict(old)) == {**old, "v": SCHEMA_VERSION}  # 1 -> 2: optional fields added
    assert event_from_dict(old) == ObsEvent(run="r", agent="a", t=2, s=4)


def test_optional_fields_and_normalisation() -> None:
    e = ObsEvent(run="r", agent="a", t=1, s=0, raw=[1, float("inf")])  # type: ignore[arg-type]
    assert e.raw == (1.0, None)
    assert event_from_dict({"kind": "obs", "run": "r", "agent": "a", "t": 0, "s": 1}).v == 2
    run = event_from_dict(RUN)
    assert isinstance(run, RunEvent) and run.histories == (1, 2, 3)
