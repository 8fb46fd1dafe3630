"""The MCAP export with derived channels from rows, by the column fold (store/mcapfold.py),
writes the file of the export by events (``Fold.apply`` on every event, the model read after
each observation), byte for byte: a pusher log with its object swaps, streams of several
episodes with masks, raw values, version-1 actions and phases, a hashed history length, a
slice, other ``derive_every`` and ``smcs_every``; and where a stretch must go through events
(a retried obs(0), an action its mask forbids, an action naming another episode) the same."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import ActionEvent, Event, ObsEvent
from sct_model.fold import Fold
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.logslice import LogSlice, read_pages, read_slice
from sensorimotor.store.mcap import write_mcap, write_mcap_pages
from tests.store.test_export_rows import mixed
from tests.synthetic import walk_events


def record_pusher(log: SqlLog, steps: int) -> None:
    from sensorimotor.adapters.sim import PusherWorld
    from sensorimotor.experiments.common import EventLog
    from sensorimotor.experiments.pusher import logged_pusher
    from sensorimotor.experiments.training import train_pusher

    world = PusherWorld()
    agent = logged_pusher(EventLog(sink=log.append), world, run="p", seed=0, histories=(1, 2, 3))
    train_pusher(steps, 0, world=world, agent=agent)
    agent.end()


@pytest.fixture
def traced(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Observations whose derived values came from a column stretch's trajectory."""
    points: list[int] = []
    original = Fold.apply_columns_traced

    def spy(self: Fold, *args: Any, **kwargs: Any) -> Any:
        out = original(self, *args, **kwargs)
        if out is not None:
            points.append(len(out.known))
        return out

    monkeypatch.setattr(Fold, "apply_columns_traced", spy)
    return points


def same_file(log: SqlLog, part: LogSlice | None = None, **settings: Any) -> bytes:
    source = part.streams_only() if part is not None else None
    by_events, by_rows = io.BytesIO(), io.BytesIO()
    a = write_mcap(read_slice(log, source), by_events, part=part, **settings)
    b = write_mcap_pages(read_pages(log, source), by_rows, part=part, **settings)
    assert a == b and a.derived
    assert by_rows.getvalue() == by_events.getvalue()
    return by_rows.getvalue()


def test_a_pusher_log_and_streams_of_episodes(tmp_path: Path, traced: list[int]) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        record_pusher(log, 600)
        log.append(list(walk_events(900, agent="walker", episode=70, label_obs=True, seed=2)))
        log.append(
            list(walk_events(300, agent="three", episode=45, objects=("cup", "ball", "small can")))
        )
        log.append(mixed(400, "mixed", label_obs=True))
        log.append(list(walk_events(200, agent="long", histories=(1, 30), seed=4)))  # hashed
        same_file(log)
        assert sum(traced) > 2000  # most observations took the column fold
        same_file(log, derive_every=3, smcs_every=7)
        cut = LogSlice(kinds=frozenset({"obs", "object"}), first_seq=700, last_seq=2500)
        same_file(log, cut)
        same_file(log, LogSlice(agent="walker", first_seq=1500), smcs_every=1)


@pytest.mark.parametrize("dialect", ["sqlite", "postgresql"])
def test_many_pages(
    dialect: str,
    tmp_path: Path,
    request: pytest.FixtureRequest,
    monkeypatch: pytest.MonkeyPatch,
    traced: list[int],
) -> None:
    """Stretches cut by pages of a few rows, and two streams' rows interleaved."""
    import sensorimotor.store.logslice as logslice

    monkeypatch.setattr(logslice, "READ_PAGE", 37)
    url = str(tmp_path / "log.db") if dialect == "sqlite" else request.getfixturevalue("pg_url")
    with SqlLog.open(url) as log:
        walkers = [list(walk_events(250, agent=f"w{k}", episode=60, seed=k)) for k in (1, 2)]
        for k in range(0, 800, 40):
            log.append(walkers[0][k : k + 40] + walkers[1][k : k + 40])
        same_file(log)
        assert len(traced) > 20


def test_an_opening_after_an_opening_goes_through_events(tmp_path: Path) -> None:
    """An obs(0) right after an obs(0) (a new episode at once, as a retry with another
    observation is): the column fold leaves such a stretch to the events."""
    events: list[Event] = [
        replace(e, episode=None) if isinstance(e, ActionEvent) else e
        for e in walk_events(120, episode=40, seed=5)
    ]
    at = next(k for k, e in enumerate(events) if isinstance(e, ObsEvent) and e.t == 0 and k > 50)
    opening = events[at]
    assert isinstance(opening, ObsEvent)
    events.insert(at, replace(opening, s=(opening.s + 1) % 5))
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(events)
        same_file(log)


def _refusal(log: SqlLog) -> tuple[str, str]:
    with pytest.raises(LogError) as by_events:
        write_mcap(read_slice(log), io.BytesIO())
    with pytest.raises(LogError) as by_rows:
        write_mcap_pages(read_pages(log), io.BytesIO())
    return str(by_events.value), str(by_rows.value)


@pytest.mark.parametrize("fault", ["forbidden", "episode"])
def test_a_refused_action_is_named_as_by_events(tmp_path: Path, fault: str) -> None:
    events: list[Event] = list(walk_events(200, episode=60, seed=6))
    at = next(
        k for k, e in enumerate(events) if isinstance(e, ActionEvent) and e.t == 30 and k > 200
    )
    action = events[at]
    assert isinstance(action, ActionEvent)
    if fault == "forbidden":  # the observation before it forbids it
        obs = events[at - 1]
        assert isinstance(obs, ObsEvent) and obs.t == action.t
        mask = tuple(a != action.a for a in range(8))
        events[at - 1] = replace(obs, mask=mask)
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        if fault == "forbidden":
            log.append(events)
        else:  # the store refuses to write it: raw SQL does, after its observation
            log.append(events[:at])
            with log.write_tx() as conn:
                conn.exec_driver_sql(
                    "INSERT INTO sct_events (stream, ep, kind, v, t, x, label, dig, at, payload) "
                    f"SELECT stream, 9, kind, v, {action.t}, {action.a}, label, dig, at, payload "
                    "FROM sct_events WHERE kind = 2 ORDER BY seq DESC LIMIT 1"
                )
        by_events, by_rows = _refusal(log)
    assert by_rows == by_events and "the fold refuses" in by_rows
