"""The export's event encoder: the object ``event_to_dict`` makes, in its order, led by the
position fields; the same bytes as ``json.dumps`` where the event holds no float or
non-ASCII text (where it does, the same JSON value)."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
    event_to_dict,
)
from sensorimotor.store.eventjson import encode_event

ids = st.text("abcxyz_-.0123456789", min_size=1, max_size=12)
# a label is printable text: no control characters (Cc) and no lone surrogates (Cs), which
# the events refuse (every store must hold what is stored)
printable = st.characters(blacklist_categories=("Cc", "Cs"))
labels = st.none() | st.text(printable, min_size=1, max_size=12).filter(lambda s: s.strip() == s)
small = st.integers(0, 2**40)
floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


def events() -> st.SearchStrategy[Event]:
    common = {"run": ids, "agent": ids, "v": st.sampled_from([1, 2])}
    return st.one_of(
        st.builds(
            ObsEvent,
            t=small,
            s=st.integers(0, 9),
            object=labels,
            raw=st.none() | st.lists(st.none() | floats, max_size=5).map(tuple),
            mask=st.none()
            | st.lists(st.booleans(), min_size=1, max_size=5).map(lambda m: (True, *m)),
            **common,
        ),
        st.builds(
            ActionEvent,
            t=small,
            a=st.integers(0, 9),
            mode=st.sampled_from(["explore", "reward", "penalty"]),
            episode=st.none() | st.integers(1, 99),
            **common,
        ),
        st.builds(RewardEvent, t=small, value=st.sampled_from([-1, 1]), **common),
        st.builds(ObjectEvent, t=small, label=labels, **common),
        st.builds(PhaseEvent, t=small, phase=st.sampled_from(["learn", "exploit"]), **common),
        st.builds(EndEvent, **common),
        st.builds(
            RunEvent,
            world=st.sampled_from(["pusher", "arena"]),
            n_actions=st.integers(1, 9),
            n_sensors=st.integers(1, 9),
            histories=st.lists(st.integers(1, 4), min_size=1, max_size=3, unique=True).map(tuple),
            seed=small,
            config=st.dictionaries(ids, st.integers() | st.text(max_size=5), max_size=3),
            **common,
        ),
    )


def old(event: Event, seq: int | None, at_ms: int | None) -> str:
    place = {} if seq is None else {"seq": seq}
    if at_ms is not None:
        place["at_ms"] = at_ms
    return json.dumps({**place, **event_to_dict(event)}, separators=(",", ":"), allow_nan=False)


@given(events(), st.none() | small, st.none() | small)
def test_the_encoder_writes_what_event_to_dict_says(
    event: Event, seq: int | None, at_ms: int | None
) -> None:
    got = encode_event(event, seq, at_ms)
    expected = old(event, seq, at_ms)
    assert list(json.loads(got)) == list(json.loads(expected))  # same fields, same order
    assert json.loads(got) == json.loads(expected)
    text = got.decode()
    plain = text.isascii() and text.isprintable() and "\\" not in text
    if plain and not any(isinstance(x, float) for x in _leaves(json.loads(got))):
        assert text == expected


def _leaves(value: object) -> list[object]:
    if isinstance(value, dict):
        return [leaf for v in value.values() for leaf in _leaves(v)]
    if isinstance(value, list):
        return [leaf for v in value for leaf in _leaves(v)]
    return [value]


def test_a_non_finite_number_in_a_run_config_is_refused() -> None:
    run = RunEvent(
        run="r", agent="a", world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0,
        config={"gain": float("nan")},
    )  # fmt: skip
    with pytest.raises(ValueError, match="no NaN or infinity"):
        encode_event(run)
