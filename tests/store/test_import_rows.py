"""An import stores its events from columns (``SqlLog.append_columns``): the rows must be
byte for byte those the event path (``SqlLog.append`` of the same events) stores, on SQLite
and PostgreSQL, for every shape of line and into a log that already has part of a stream."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import import_jsonl, read_columns, write_jsonl
from sensorimotor.store.log import SqlLog
from tests.store.conftest import PG_URL
from tests.store.test_writers import folds_strictly, jsonl, start, steps


def run(agent: str) -> RunEvent:
    return RunEvent(
        run=f"r-{agent}",
        agent=agent,
        world="w",
        n_actions=3,
        n_sensors=4,
        histories=(1, 2),
        seed=1,
    )


def mixed(*, repeat: bool = True) -> list[Event]:
    """Two agents interleaved, with every shape of event: plain obs, action, reward and
    object events, and obs with raw values or a mask, actions naming no episode, phases,
    a repeated line (a duplicate) and the end."""
    out: list[Event] = [run("a"), run("b"), PhaseEvent(run="r-a", agent="a", t=0, phase="p")]
    for episode in (1, 2, 3):
        for agent in ("a", "b"):
            ids = {"run": f"r-{agent}", "agent": agent}
            label = None if episode == 2 else f"thing{episode}"
            out.append(ObjectEvent(**ids, t=0, label=label))
        for t in range(40):
            for agent in ("a", "b"):
                ids = {"run": f"r-{agent}", "agent": agent}
                if agent == "b" and t % 7 == 3:
                    obs: ObsEvent = ObsEvent(**ids, t=t, s=t % 4, raw=(0.5, None))
                elif agent == "b" and t % 11 == 5:
                    obs = ObsEvent(**ids, t=t, s=t % 4, mask=(True, False, True))
                else:
                    obs = ObsEvent(**ids, t=t, s=t % 4, object=label)
                out.append(obs)
                if t == 39:
                    continue  # the episode ends after its observation
                a = 0 if obs.mask is not None else (t + episode) % 3
                named = None if t % 5 == 0 else episode
                mode = "reward" if t % 3 else "explore"
                out.append(ActionEvent(**ids, t=t, a=a, mode=mode, episode=named))
                if t % 2:
                    out.append(RewardEvent(**ids, t=t, value=1 if t % 4 == 1 else -1))
                    if t == 9 and repeat:
                        out.append(out[-1])  # the same line twice: a duplicate
    out.append(EndEvent(run="r-a", agent="a"))
    return out


def rows(log: SqlLog) -> dict[str, list[Any]]:
    """Every stored row (``at`` aside, the commit time), and the streams and labels."""
    with log.engine.connect() as conn:
        return {
            "events": conn.execute(
                text(
                    "SELECT seq, stream, ep, kind, v, t, x, label, dig, payload "
                    "FROM sct_events ORDER BY seq"
                )
            ).all(),
            "streams": conn.execute(text("SELECT * FROM sct_streams ORDER BY id")).all(),
            "labels": conn.execute(text("SELECT * FROM sct_labels ORDER BY id")).all(),
        }


@pytest.fixture(params=("sqlite", "postgresql"))
def two_logs(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[str, str]:
    """Two fresh logs of one backend."""
    if request.param == "sqlite":
        return str(tmp_path / "columns.db"), str(tmp_path / "events.db")
    return str(request.getfixturevalue("pg_url")), str(request.getfixturevalue("pg_url_second"))


@pytest.fixture
def pg_url_second(pg_url: str) -> Iterator[str]:
    """A second fresh schema beside ``pg_url``'s (dropped afterwards)."""
    import psycopg

    schema = pg_url.rsplit("search_path%3D", 1)[-1]
    other = f"{schema}_b"
    plain = PG_URL.replace("postgresql+psycopg://", "postgresql://", 1)
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{other}"')
    try:
        yield pg_url.replace(f"search_path%3D{schema}", f"search_path%3D{other}")
    finally:
        with psycopg.connect(plain, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{other}" CASCADE')


def write(path: Path, events: list[Event]) -> Path:
    with path.open("w", encoding="utf-8") as fh:
        write_jsonl(events, fh)
    return path


def test_the_columns_store_the_rows_the_events_store(
    two_logs: tuple[str, str], tmp_path: Path
) -> None:
    events = mixed()
    path = write(tmp_path / "mixed.jsonl", events)
    batch, _lines = read_columns(path)
    assert batch.plain.sum() > len(events) // 2  # most rows go as columns
    by_columns, by_events = two_logs
    with SqlLog.open(by_columns) as log:
        report = import_jsonl(log, path)
        got = rows(log)
    with SqlLog.open(by_events) as log:
        receipt = CheckedLog(log).append(events)
        want = rows(log)
    assert report.stored == receipt.stored == len(events) - 6  # a duplicate per episode, agent
    assert got == want


def test_an_import_after_part_of_its_streams_stores_the_same_rows(
    two_logs: tuple[str, str], tmp_path: Path
) -> None:
    """The whole file into a log with its first third: the events there are skipped, the
    episode count and the labels go on from what the log holds."""
    events = mixed(repeat=False)
    cut = len(events) // 3
    whole = write(tmp_path / "whole.jsonl", events)
    by_columns, by_events = two_logs
    with SqlLog.open(by_columns) as log:
        CheckedLog(log).append(events[:cut])
        report = import_jsonl(log, whole)
        assert (report.stored, report.duplicates) == (len(events) - cut, cut)
        assert import_jsonl(log, whole).stored == 0  # all there already
        got = rows(log)
    with SqlLog.open(by_events) as log:
        CheckedLog(log).append(events[:cut])
        CheckedLog(log).append(events)
        want = rows(log)
    assert got == want


def test_a_continuation_alone_is_numbered_on(tmp_path: Path) -> None:
    """A file that goes on from the log's last episode, with no run event: its rows are
    numbered on from the stored count (which the column path reads from the log)."""
    events = mixed()
    cut = next(i for i, e in enumerate(events) if isinstance(e, ObjectEvent) and i > 200)
    rest = write(tmp_path / "rest.jsonl", events[cut:])
    logs = []
    for name in ("columns", "events"):
        with SqlLog.open(str(tmp_path / f"{name}.db")) as log:
            CheckedLog(log).append(events[:cut])
            if name == "columns":
                import_jsonl(log, rest)
            else:
                CheckedLog(log).append(events[cut:])
            logs.append(rows(log))
    assert logs[0] == logs[1]


def test_an_action_in_another_episode_than_its_stream_is_refused(tmp_path: Path) -> None:
    """A stored stream whose episode count is not the fold's (a log written before the
    write-time rule: an obs the fold refuses opened an episode in the store's count): an
    action naming the fold's episode does not fall into the stored one; the column path
    refuses it as the event path does, and stores nothing."""
    ids = {"run": "r-a", "agent": "a"}
    steps: list[Event] = []
    for t in range(40):
        steps += [ObsEvent(**ids, t=t, s=3), ActionEvent(**ids, t=t, a=1, episode=2)]
    file = write(tmp_path / "in.jsonl", steps)
    said = []
    for name in ("columns", "events"):
        with SqlLog.open(str(tmp_path / f"{name}.db")) as log:
            log.append([run("a"), ObsEvent(**ids, t=0, s=1), ObsEvent(**ids, t=0, s=9)])
            before = rows(log)
            with pytest.raises(LogError, match="names episode 2, but it follows episode 3") as e:
                if name == "columns":
                    import_jsonl(log, file)
                else:
                    CheckedLog(log).append(steps)
            said.append(str(e.value))
            assert rows(log) == before
    assert said[0] == said[1]


def test_columns_another_writer_moved_are_checked_anew(sql_db: str, tmp_path: Path) -> None:
    """The column path keeps the write discipline: A read the stream (t = 3), B moved it on
    (to t = 30); A's append of a continuation from t = 3 (which follows what A read)
    conflicts under the write lock, is checked anew after B's rows and refused, storing
    nothing; a continuation of B's rows goes in."""
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 3)])
    with SqlLog.open(sql_db) as a_log, SqlLog.open(sql_db) as b_log:
        a, b = CheckedLog(a_log), CheckedLog(b_log)
        a.admit([start("r")])  # A reads the stream (t = 3) ...
        a.undo()
        b.append(steps("r", 3, 30, s=2)[1:])  # ... B continues it ...
        other = read_columns(jsonl(tmp_path / "other.jsonl", steps("r", 3, 30, s=3)[1:]))[0]
        assert other.plain.all()
        with pytest.raises(Refused, match=r"does not follow|needs"):
            a.append_columns(other)  # ... then A's other continuation
        assert a_log.last_seq() == 1 + 7 + 54
        on = read_columns(jsonl(tmp_path / "on.jsonl", steps("r", 30, 60, s=2)[1:]))[0]
        assert a.append_columns(on).stored == len(on) == 60
        assert folds_strictly(a_log).position("r", "a").t == 60


def test_many_streams_interleaved_store_the_same_rows(
    two_logs: tuple[str, str], tmp_path: Path
) -> None:
    """More streams than a batch looks for one at a time (they are grouped by a sort)."""
    agents = [f"a{i}" for i in range(12)]
    per_agent = [[start(f"r{a}", a), *steps(f"r{a}", 0, 20, agent=a)] for a in agents]
    events = [e for at_once in zip(*per_agent, strict=True) for e in at_once]
    path = write(tmp_path / "many.jsonl", events)
    by_columns, by_events = two_logs
    with SqlLog.open(by_columns) as log:
        assert import_jsonl(log, path).stored == len(events)
        got = rows(log)
    with SqlLog.open(by_events) as log:
        CheckedLog(log).append(events)
        want = rows(log)
    assert got == want
