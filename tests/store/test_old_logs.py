"""Logs of schema version 1 (actions that name no episode): replayed by columns, as fast as
a current log, and ``sct log upgrade`` copying one into a log of the current version."""

from __future__ import annotations

import importlib
import json
import sqlite3
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import SCHEMA_VERSION, ActionEvent, Event
from sensorimotor.cli.main import main
from sensorimotor.store.codec import column_versions
from sensorimotor.store.jsonl import write_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from sensorimotor.store.scan import scan_log
from sensorimotor.store.upgrade import fold_difference
from tests.synthetic import walk_events

replay_module = importlib.import_module("sensorimotor.store.replay")


def version_one(events: list[Event]) -> list[Event]:
    """The events as schema version 1 wrote them: no action names its episode."""
    return [
        ActionEvent(run=e.run, agent=e.agent, t=e.t, a=e.a, mode=e.mode)
        if isinstance(e, ActionEvent)
        else e
        for e in events
    ]


def old_events(steps: int = 3_000, *, agent: str = "agent1") -> list[Event]:
    return version_one(list(walk_events(steps, episode=400, agent=agent, seed=3)))


def make_log(path: Path, *streams: list[Event]) -> str:
    with SqlLog.open(str(path)) as log:
        for events in streams:
            log.append(events)
    return str(path)


def action_versions(path: str) -> set[int]:
    with sqlite3.connect(path) as con:
        return {v for (v,) in con.execute("SELECT DISTINCT v FROM sct_events WHERE kind = 2")}


@pytest.fixture
def old_log(tmp_path: Path) -> str:
    path = make_log(tmp_path / "old.db", old_events())
    assert action_versions(path) == {1}
    return path


def test_version_one_reads_as_columns_as_long_as_its_upcast_only_adds_optional_fields() -> None:
    assert column_versions() == (1, SCHEMA_VERSION)  # version 2 added mask and episode only


def test_the_actions_of_a_version_one_log_are_read_as_columns(old_log: str) -> None:
    """The scan decodes only the rows that are not steps (run, object, phase, end): an
    action that names no episode is a column like any other, so the stretches of steps stay
    whole (before, each such action was decoded and broke them, one step at a time)."""
    with SqlLog.open(old_log, create=False) as log:
        scan = scan_log(log)
    assert scan.packed
    assert {stored.event.kind for stored in scan.events} <= {"run", "object", "phase", "end"}
    assert len(scan.events) < 20


def test_a_version_one_log_folds_by_columns_as_it_does_event_by_event(
    old_log: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sensorimotor.store.scan.CHUNK", 500)  # many windows
    restarted: list[bool] = []
    real = replay_module._replay_columns

    def spy(*args: Any, **kwargs: Any) -> Any:
        restarted.append(True)
        return real(*args, **kwargs)

    monkeypatch.setattr(replay_module, "_replay_columns", spy)
    streamed = replay(old_log, timeline_points=10)
    assert streamed.vectorized and restarted == []  # read and folded in one pass
    columns = replay(old_log, timeline_points=10, overlap=False)
    one_by_one = replay(old_log, timeline_points=10, vectorized=False)
    assert not one_by_one.vectorized
    for other in (columns, one_by_one):
        assert fold_difference(streamed.fold, other.fold) is None
        assert streamed.fold.summary() == other.fold.summary()
    assert streamed.fold.agents[("run1", "agent1")].model.total_steps == 3_000


def test_a_log_of_two_streams_of_version_one_folds_alike(tmp_path: Path) -> None:
    path = make_log(tmp_path / "two.db", old_events(800), old_events(900, agent="agent2"))
    fast = replay(path)
    slow = replay(path, vectorized=False)
    assert fold_difference(fast.fold, slow.fold) is None
    assert len(fast.fold.agents) == 2


def sct(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_upgrade_writes_a_copy_at_the_current_schema_that_folds_the_same(
    old_log: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with sqlite3.connect(old_log) as con:
        before = con.execute("SELECT * FROM sct_events ORDER BY seq").fetchall()
    copy = str(tmp_path / "new.db")
    code, out, err = sct(capsys, "log", "upgrade", old_log, copy, "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["verified"] and result["skipped"] == 0
    assert result["events"] == len(before) and result["upcast_actions"] == 3_000
    assert action_versions(copy) == {SCHEMA_VERSION}
    with SqlLog.open(copy, create=False) as log:
        actions = [s.event for s in log.read(0) if isinstance(s.event, ActionEvent)]
    assert actions and all(a.episode is not None for a in actions)
    assert [a.episode for a in actions][::400] == list(range(1, 9))
    assert fold_difference(replay(old_log).fold, replay(copy).fold) is None
    with sqlite3.connect(old_log) as con:  # the source is never changed
        assert con.execute("SELECT * FROM sct_events ORDER BY seq").fetchall() == before
    code, out, _ = sct(capsys, "log", "upgrade", copy, str(tmp_path / "again.db"))
    assert code == 0 and "0 actions now name their episode" in out


def test_an_upgrade_of_an_import_of_a_version_one_export(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A JSON Lines export of version 1 (``v`` 1 on every line) imported, then upgraded."""
    lines = tmp_path / "old.jsonl"
    with lines.open("w") as fh:
        write_jsonl(old_events(600), fh)
    lines.write_text(
        "".join(
            json.dumps({**json.loads(line), "v": 1}) + "\n"
            for line in lines.read_text().splitlines()
        )
    )
    db, copy = str(tmp_path / "imported.db"), str(tmp_path / "upgraded.db")
    assert sct(capsys, "log", "import", str(lines), "--db", db)[0] == 0
    assert action_versions(db) == {1}
    code, out, _ = sct(capsys, "log", "upgrade", db, copy)
    assert code == 0 and "600 actions now name their episode" in out
    assert action_versions(copy) == {SCHEMA_VERSION}


@pytest.mark.parametrize("where", ["same", "exists"])
def test_upgrade_never_writes_in_place_or_over_a_file(
    where: str, old_log: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = old_log if where == "same" else str(tmp_path / "there.db")
    if where == "exists":
        Path(target).write_text("mine")
    code, _, err = sct(capsys, "log", "upgrade", old_log, target)
    assert code == 2
    assert ("is SRC" if where == "same" else "exists") in err and "Traceback" not in err
    if where == "exists":
        assert Path(target).read_text() == "mine"


def test_upgrade_of_a_missing_log_names_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing, copy = tmp_path / "missing.db", tmp_path / "copy.db"
    code, _, err = sct(capsys, "log", "upgrade", str(missing), str(copy))
    assert code != 0 and str(missing) in err and "Traceback" not in err
    assert not copy.exists()


def test_a_version_one_log_reads_as_columns_on_every_sql_backend(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(old_events(1_200))
        scan = scan_log(log)
        assert scan.packed and len(scan.events) < 10  # no action decoded
        fast = replay(log, use_snapshots=False)
        slow = replay(log, use_snapshots=False, vectorized=False)
    assert fast.vectorized and fold_difference(fast.fold, slow.fold) is None


def test_upgrade_into_a_database_that_holds_events_is_refused(
    old_log: str, sql_db: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(old_events(10))
    code, _, err = sct(capsys, "log", "upgrade", old_log, sql_db)
    why = "holds events already" if "://" in sql_db else "exists"  # a file is never reused
    assert code != 0 and why in err and "Traceback" not in err
    with SqlLog.open(sql_db, create=False) as log:
        assert log.last_seq() == len(old_events(10))  # untouched
