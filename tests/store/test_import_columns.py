"""Property: the column check of a batch (``CheckedLog.admit`` of events and
``CheckedLog.admit_columns`` of a file's columns, stretches by ``admit_columns``) takes, skips
and refuses exactly what the fold's gate does event by event, names the same first refused
event and leaves the same positions."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sct_model.events import ActionEvent, Event, ObjectEvent, ObsEvent, RewardEvent
from sct_model.fold import FoldError, Gate
from sensorimotor.store.checked import MIN_STRETCH, CheckedLog, Refused
from sensorimotor.store.eventcolumns import EventColumns, parse_columns
from sensorimotor.store.eventjson import encode_event
from sensorimotor.store.jsonl import LineReader
from sensorimotor.store.recorder import InMemoryRecorder
from tests.store.test_write_rule_property import AGENTS, N_ACTIONS, N_SENSORS, events, run_event


@st.composite
def regular(draw: st.DrawFn, agent: str) -> list[Event]:
    """What a writer writes for one agent: its run, then episodes of obs, action, reward
    and object events (long enough to be checked as columns)."""
    ids = {"run": f"r-{agent}", "agent": agent}
    out: list[Event] = [run_event(agent)]
    for episode in range(1, draw(st.integers(1, 4)) + 1):
        if draw(st.booleans()):
            out.append(ObjectEvent(**ids, t=0, label=draw(st.sampled_from(("can", "box", None)))))
        for t in range(draw(st.integers(1, 30))):
            raw = draw(st.sampled_from((None, None, (0.5, None))))  # raw: kept as an event
            out.append(ObsEvent(**ids, t=t, s=draw(st.integers(0, N_SENSORS - 1)), raw=raw))
            if draw(st.integers(0, 9)) == 0:
                break  # an episode that ends after its observation
            named = draw(st.sampled_from((None, episode)))
            a = draw(st.integers(0, N_ACTIONS - 1))
            out.append(ActionEvent(**ids, t=t, a=a, episode=named))
            if draw(st.booleans()):
                out.append(RewardEvent(**ids, t=t, value=draw(st.sampled_from((1, -1)))))
            if draw(st.integers(0, 9)) == 0:
                out.append(ObjectEvent(**ids, t=t, label=draw(st.sampled_from(("can", "box")))))
    return out


@st.composite
def mutated(draw: st.DrawFn) -> list[Event]:
    """Regular streams of both agents, interleaved, with a few events repeated, dropped,
    swapped or changed, and some of the random mix of the write-rule property."""
    streams = [draw(regular(agent)) for agent in AGENTS]
    out: list[Event] = []
    while any(streams):
        pick = draw(st.sampled_from([s for s in streams if s]))
        out.append(pick.pop(0))
    for _ in range(draw(st.integers(0, 3))):
        if not out:
            break
        i = draw(st.integers(0, len(out) - 1))
        how = draw(st.sampled_from(("repeat", "drop", "swap", "change", "mix")))
        if how == "repeat":
            out.insert(draw(st.integers(i, len(out))), out[i])
        elif how == "drop":
            del out[i]
        elif how == "swap" and i + 1 < len(out):
            out[i], out[i + 1] = out[i + 1], out[i]
        elif how == "change":
            e = out[i]
            if isinstance(e, ObsEvent):
                out[i] = ObsEvent(
                    run=e.run,
                    agent=e.agent,
                    t=e.t,
                    s=draw(st.integers(0, N_SENSORS)),
                    mask=draw(st.sampled_from((None, (True, False, True)))),
                )
            elif isinstance(e, ActionEvent):
                out[i] = ActionEvent(
                    run=e.run,
                    agent=e.agent,
                    t=e.t,
                    a=draw(st.integers(0, N_ACTIONS)),
                    episode=draw(st.sampled_from((None, 1, 2, 3))),
                )
        elif how == "mix":
            out[i:i] = draw(events())
    return out


def one_by_one(gate: Gate, batch: list[Event]) -> list[Event] | tuple[int, str]:
    """The gate's verdict on ``batch``, event by event: the new events, or (index, why) of
    the first refused one (the gate is then where it was before the batch is not kept)."""
    fresh: list[Event] = []
    for index, event in enumerate(batch):
        try:
            if gate.admit(event):
                fresh.append(event)
        except FoldError as exc:
            return index, str(exc)
    return fresh


def columns_of(batch: list[Event]) -> EventColumns:
    """``batch`` as an import reads it from its JSON Lines."""
    lines = [encode_event(e) for e in batch]
    reader = LineReader("<test>")
    return parse_columns(lines, lambda i: reader.event(i + 1, lines[i].decode()))


@settings(max_examples=300, deadline=None)
@given(mutated(), st.integers(0, 100), st.booleans())
def test_columns_admit_what_the_gate_admits(batch: list[Event], cut: int, as_file: bool) -> None:
    checked = CheckedLog(InMemoryRecorder())
    gate = Gate()
    for part in (batch[:cut], batch[cut:]):  # two batches: the second starts mid-stream
        before = {k: p.copy() for k, p in gate.positions.items()}
        want = one_by_one(gate, part)
        try:
            if as_file:
                columns = columns_of(part)
                assert columns.to_list() == part
                new = checked.admit_columns(columns)
                got: list[Event] | tuple[int, str] = [part[i] for i in np.flatnonzero(new)]
            else:
                got = checked.admit(part)
        except Refused as exc:
            got = (exc.index, exc.reason)
        assert got == want
        if isinstance(want, tuple):  # refused: nothing moved
            gate.positions = before
            assert checked.gate.positions == before
            return
        assert checked.gate.positions == gate.positions


def stretch_sizes(check: Callable[[CheckedLog, list[Event]], object]) -> list[int]:
    """The stretches a check of a writer's stream takes as columns (the property above
    would pass with every event taken one by one)."""
    from sensorimotor.store import checked as module

    stream = [
        run_event("a"),
        *(
            e
            for t in range(4 * MIN_STRETCH)
            for e in (
                ObsEvent(run="r-a", agent="a", t=t, s=t % N_SENSORS, raw=(0.5,) if t % 2 else None),
                ActionEvent(run="r-a", agent="a", t=t, a=t % N_ACTIONS, episode=1),
                RewardEvent(run="r-a", agent="a", t=t, value=1),
            )
        ),
    ]
    taken: list[int] = []
    original = module.admit_columns

    def spy(position: Any, stretch: Any) -> bool:
        ok = original(position, stretch)
        taken.append(len(stretch.kind) if ok else 0)
        return ok

    module.admit_columns = spy  # type: ignore[assignment]
    try:
        check(CheckedLog(InMemoryRecorder()), stream)
    finally:
        module.admit_columns = original
    return [len(stream) - 1, *taken]


def test_a_long_regular_stretch_is_checked_as_columns() -> None:
    def of_events(checked: CheckedLog, stream: list[Event]) -> None:
        assert checked.admit(stream) == stream

    def of_columns(checked: CheckedLog, stream: list[Event]) -> None:
        batch = columns_of(stream)
        assert batch.plain.sum() == len(stream) - 1 - 2 * MIN_STRETCH  # not run, obs with raw
        assert checked.admit_columns(batch).all()

    for check in (of_events, of_columns):
        whole, *taken = stretch_sizes(check)
        assert taken == [whole]
