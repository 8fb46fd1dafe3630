"""Replay: vectorized equals event by event; other history lengths; prefixes, runs, agents;
the determinism check; snapshots that are used only when valid."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sct_model.belief import BeliefConfig
from sct_model.events import SCHEMA_VERSION, ActionEvent, Event, ObsEvent, PhaseEvent
from sct_model.fold import Fold
from sensorimotor.store import scan as scan_module
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import (
    decode_snapshot,
    encode_snapshot,
    list_snapshots,
    load_snapshot,
    save_snapshot,
    scope_of,
)
from tests.synthetic import decided_events, walk_events

replay_module = importlib.import_module("sensorimotor.store.replay")


def two_agents() -> list[Event]:
    a = list(walk_events(900, episode=150, label_obs=True, reward_share=0.4, seed=1))
    b = list(walk_events(600, run="run2", agent="bot", episode=200, seed=2, n_sensors=3))
    mixed: list[Event] = []
    for i in range(max(len(a), len(b))):  # interleaved, as two services would write them
        mixed.extend(x[i] for x in (a, b) if i < len(x))
    return mixed


@pytest.fixture
def log_path(tmp_path: Path) -> Path:
    path = tmp_path / "log.db"
    with SqlLog.open(str(path)) as log:
        log.append(two_agents())
    return path


def tables(fold: Fold) -> dict[Any, Any]:
    """Every count of every agent's model, as plain data."""
    out = {}
    for key, state in fold.agents.items():
        m = state.model
        for h in m.histories:
            for obj in (None, *m.object_labels):
                t = m.smc_table(h, obj)
                out[(key, h, obj)] = {name: np.asarray(v).tolist() for name, v in t.items()}
    return out


def same_model(a: Fold, b: Fold) -> None:
    assert tables(a) == tables(b)
    sa, sb = a.summary(), b.summary()
    for x, y in zip(sa["agents"], sb["agents"], strict=True):
        bx, by = x.pop("belief"), y.pop("belief")
        assert x == y
        for h in bx:
            assert bx[h].keys() == by[h].keys()
            for label in bx[h]:
                assert bx[h][label] == pytest.approx(by[h][label], abs=1e-9)


def test_vectorized_replay_equals_event_by_event(log_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        fast = replay(log, use_snapshots=False)
        slow = replay(log, vectorized=False)
        memory = InMemoryRecorder()
        memory.append([s.event for s in log.read()])
    assert fast.vectorized and not slow.vectorized
    assert fast.folded == slow.folded == fast.last_seq
    same_model(fast.fold, slow.fold)
    same_model(fast.fold, replay(memory).fold)
    assert len(fast.fold.agents) == 2
    assert fast.fold.summary()["agents"][0]["steps"] == 900


@pytest.mark.parametrize("histories", [(1, 2, 3, 4, 5), (2,), (3, 1)])
def test_any_history_lengths(log_path: Path, histories: tuple[int, ...]) -> None:
    result = replay(str(log_path), histories=histories)
    for agent in result.fold.summary()["agents"]:
        assert list(agent["histories"]) == [str(h) for h in sorted(histories)]
    reference = replay(str(log_path), histories=histories, vectorized=False)
    same_model(result.fold, reference.fold)


def test_own_histories_by_default_and_belief_settings(log_path: Path) -> None:
    result = replay(str(log_path), belief=BeliefConfig("leaky", decay=0.5))
    assert [list(a["histories"]) for a in result.fold.summary()["agents"]] == [
        ["1", "2", "3"],
        ["1", "2", "3"],
    ]
    assert "leaky" in result.fold.version_tag
    assert replay(str(log_path), belief=None).fold.version_tag.endswith("belief=none")


def test_prefix_equals_the_log_cut_there(log_path: Path, tmp_path: Path) -> None:
    upto = 1234
    with SqlLog.open(str(log_path), create=False) as log:
        head = [s.event for s in log.read(0, upto)]
        prefix = replay(log, upto=upto, use_snapshots=False)
    cut = tmp_path / "cut.db"
    with SqlLog.open(str(cut)) as log:
        log.append(head)
        whole = replay(log)
    assert prefix.last_seq == upto and prefix.folded == upto
    same_model(prefix.fold, whole.fold)


def test_one_run_or_one_agent(log_path: Path, tmp_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        only = replay(log, run="run2", use_snapshots=False)
        by_agent = replay(log, agent="bot", use_snapshots=False)
        events = [s.event for s in log.read(run="run2")]
    assert list(only.fold.agents) == [("run2", "bot")]
    alone = InMemoryRecorder()
    alone.append(events)
    same_model(only.fold, replay(alone).fold)
    same_model(only.fold, by_agent.fold)


def test_determinism_check(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    decided = decided_events(400)
    with SqlLog.open(str(path)) as log:
        log.append(decided)
        log.append(list(walk_events(300, run="random", seed=3)))
        own = replay(log, verify=True, run="run1")
        stats = own.fold.verify_stats()
        assert stats["decisions"] == sum(isinstance(e, ActionEvent) for e in decided)
        assert stats["share"] == 1.0
        assert own.report()["determinism"]["share"] == 1.0
        other = replay(log, verify=True, run="random").fold.verify_stats()
        assert other["decisions"] == 300 and other["share"] < 0.9


def test_snapshot_and_tail_equal_a_full_replay(log_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        last = log.last_seq()
        first = replay(log, upto=last // 2, save=True)
        assert first.snapshot_seq is None
        assert [s.seq for s in list_snapshots(log)] == [last // 2]
        resumed = replay(log)
        full = replay(log, use_snapshots=False)
    assert resumed.snapshot_seq == last // 2
    assert resumed.folded == last - last // 2
    same_model(resumed.fold, full.fold)
    assert resumed.fold.summary()["events"] == full.fold.summary()["events"]


def test_snapshot_of_another_version_or_scope_is_ignored(log_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        replay(log, upto=500, save=True)  # histories of each run
        assert replay(log, histories=(1, 2)).snapshot_seq is None
        assert replay(log, run="run2").snapshot_seq is None
        assert replay(log, upto=400).snapshot_seq is None  # the snapshot is past seq 400
        assert replay(log, verify=True).snapshot_seq is None
        assert replay(log).snapshot_seq == 500


def test_a_snapshot_that_does_not_restore_is_not_trusted(log_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        good = replay(log, upto=300, save=True)
        tag = good.fold.version_tag
        with log.write_tx(lock_events=False) as conn:  # a later one, with the right tag
            conn.exec_driver_sql(
                "INSERT INTO sct_snapshots (seq, tag, scope, created, blob) "
                "VALUES (900, ?, ?, 0, ?)",
                (tag, scope_of(), b"not a snapshot at all"),
            )
        found = load_snapshot(log, tag)
        assert found is not None and found[0] == 300
        resumed = replay(log)
        assert resumed.snapshot_seq == 300
        same_model(resumed.fold, replay(log, use_snapshots=False).fold)


def test_a_snapshot_whose_content_has_another_tag_is_not_trusted(log_path: Path) -> None:
    with SqlLog.open(str(log_path), create=False) as log:
        other = replay(log, upto=600, histories=(1,), use_snapshots=False).fold
        mine = Fold()
        with log.write_tx(lock_events=False) as conn:  # filed under my tag, made by another
            conn.exec_driver_sql(
                "INSERT INTO sct_snapshots (seq, tag, scope, created, blob) "
                "VALUES (600, ?, ?, 0, ?)",
                (mine.version_tag, scope_of(), encode_snapshot(other)),
            )
        assert load_snapshot(log, mine.version_tag) is None
        assert replay(log).snapshot_seq is None
        save_snapshot(log, replay(log, upto=700, use_snapshots=False).fold, 700)
        assert replay(log).snapshot_seq == 700


def test_fold_errors_name_the_event(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    events = list(walk_events(20, end=False, n_actions=3))
    bad = ActionEvent(run="run1", agent="agent1", t=20, a=7)  # a >= n_actions
    with SqlLog.open(str(path)) as log:
        log.append([*events, bad, ObsEvent(run="run1", agent="agent1", t=21, s=0)])
        with pytest.raises(LogError, match=rf"event seq {len(events) + 1}: action a=7"):
            replay(log, strict=True)
        # by default they are skipped and counted: the log still replays
        result = replay(log)
        assert [seq for seq, _why in result.skipped] == [len(events) + 1, len(events) + 2]
        assert "out of range" in result.skipped[0][1]
        assert "does not follow" in result.skipped[1][1]
        assert result.report()["skipped"]["count"] == 2
        assert result.fold.agents[("run1", "agent1")].t == 20


def test_empty_log_and_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "log.db"
    SqlLog.open(str(path)).close()
    result = replay(str(path))
    assert (result.last_seq, result.folded, result.fold.agents) == (0, 0, {})
    with SqlLog.open(str(path)) as log:
        log.append(list(walk_events(100)))
    replay(str(path))  # no progress asked for: nothing drawn
    assert capsys.readouterr().out == ""

    class Told:
        def __init__(self) -> None:
            self.stages: list[tuple[str, int]] = []
            self.done: dict[str, int] = {}

        def start(self, what: str, total: int) -> None:
            self.stages.append((what, total))

        def advance(self, n: int) -> None:
            what = self.stages[-1][0]
            self.done[what] = self.done.get(what, 0) + n

    for how in ({}, {"overlap": False}, {"vectorized": False}):
        told = Told()
        assert replay(str(path), progress=told, **how).folded == 100 * 3 + 5
        assert told.stages and told.stages[-1] == ("folding", 100 * 3 + 5), how
        assert told.done["folding"] == 100 * 3 + 5


def test_timeline(log_path: Path) -> None:
    result = replay(str(log_path), timeline_points=5)
    series = result.timeline["run1/agent1"]
    assert 1 <= len(series) <= 5
    assert series[-1]["events"] == result.folded
    assert set(series[-1]["belief"]) == {"1", "2", "3"}
    assert set(series[-1]["belief"]["1"]) == {"cup", "ball"}
    assert replay(str(log_path)).timeline == {}


def test_replay_and_snapshots_on_every_sql_backend(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(two_agents())
        last = log.last_seq()
        fast = replay(log, use_snapshots=False)
        same_model(fast.fold, replay(log, vectorized=False).fold)
        replay(log, upto=last - 700, save=True)
        resumed = replay(log)
        assert resumed.snapshot_seq == last - 700
        same_model(resumed.fold, fast.fold)
        one = replay(log, agent="bot", upto=1000, use_snapshots=False)
        assert list(one.fold.agents) == [("run2", "bot")] and one.last_seq == 1000


def one_stream(seed: int = 7) -> list[Event]:
    """One agent's run with phase events in the middle of episodes (each ends a stretch of
    step rows), object events before each episode (folded inside a stretch) and an end."""
    events: list[Event] = []
    for k, event in enumerate(walk_events(1_500, episode=130, reward_share=0.6, seed=seed)):
        events.append(event)
        if isinstance(event, ObsEvent) and k % 577 == 3:
            phase = "exploit" if k % 2 else "explore"
            events.append(PhaseEvent(run=event.run, agent=event.agent, t=event.t, phase=phase))
    return events


def report_of(result: Any) -> dict[str, Any]:
    report = result.report()
    report.pop("seconds")
    return dict(report)


@pytest.mark.parametrize("chunk", [64, 1 << 18])
def test_overlapped_read_and_fold_equals_reading_first(
    sql_db: str, chunk: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Folding one stream while a thread reads the next rows gives the report (timeline
    included) of reading everything first, across windows, cuts and decoded rows."""
    monkeypatch.setattr("sensorimotor.store.scan.CHUNK", chunk)
    monkeypatch.setattr(replay_module, "MIN_CHUNK", 50)
    with SqlLog.open(sql_db) as log:
        log.append(one_stream())
        last = log.last_seq()
    streamed: list[int] = []
    real = scan_module.stream_scan

    def spy(*args: Any, **kwargs: Any) -> Any:
        found = real(*args, **kwargs)
        streamed.append(found is not None)
        return found

    monkeypatch.setattr(replay_module, "stream_scan", spy)
    for points in (0, 40, 300):
        for upto in (None, last // 3, 5):
            kw: dict[str, Any] = {"timeline_points": points, "upto": upto, "use_snapshots": False}
            a = replay(sql_db, **kw)
            b = replay(sql_db, overlap=False, **kw)
            assert report_of(a) == report_of(b), (points, upto)
            same_model(a.fold, b.fold)
    assert streamed and all(streamed)


def test_overlapped_fold_of_one_selected_stream(
    log_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sensorimotor.store.scan.CHUNK", 100)
    for agent in ("bot", "agent1"):
        a = replay(str(log_path), agent=agent, timeline_points=40)
        b = replay(str(log_path), agent=agent, timeline_points=40, overlap=False)
        assert report_of(a) == report_of(b)


def test_overlapped_fold_restarts_where_the_packed_read_cannot_take_a_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A row of a schema version whose columns the packed read cannot take (here: version
    1, made one such for the test) in a later window: the streamed fold stops there and the
    replay folds the log again, reading plain columns; the result is the same."""
    monkeypatch.setattr("sensorimotor.store.scan.CHUNK", 64)
    monkeypatch.setattr("sensorimotor.store.scan.column_versions", lambda: (SCHEMA_VERSION,))
    restarted: list[bool] = []
    real = replay_module._replay_columns

    def spy(*args: Any, **kwargs: Any) -> Any:
        restarted.append(True)
        return real(*args, **kwargs)

    monkeypatch.setattr(replay_module, "_replay_columns", spy)
    events = one_stream()
    at = next(
        i for i, e in enumerate(events) if isinstance(e, ActionEvent) and i > len(events) // 2
    )
    old = events[at]
    assert isinstance(old, ActionEvent)
    events[at] = ActionEvent(run=old.run, agent=old.agent, t=old.t, a=old.a)  # stored as v1
    path = tmp_path / "log.db"
    with SqlLog.open(str(path)) as log:
        log.append(events)
    a = replay(str(path), timeline_points=40)
    assert restarted == [True]
    b = replay(str(path), timeline_points=40, overlap=False)
    assert report_of(a) == report_of(b)
    assert a.fold.agents[(old.run, old.agent)].model.total_steps == 1_500


def test_a_snapshot_encodes_the_fold_and_refuses_what_is_not_one() -> None:
    fold = Fold()
    fold.apply_all(one_stream()[:500])
    back = decode_snapshot(encode_snapshot(fold))
    assert back.summary() == fold.summary()
    with pytest.raises(ValueError, match="not an sct snapshot"):
        decode_snapshot(b"garbage")


def five_streams() -> list[Event]:
    """Five streams, interleaved: two runs of one agent, three of others, one shape apart."""
    parts = [
        list(walk_events(500, run=f"run{i}", agent=f"ag{i % 3}", episode=90 + 20 * i, seed=i))
        for i in range(5)
    ]
    mixed: list[Event] = []
    for i in range(max(map(len, parts))):
        mixed.extend(x[i] for x in parts if i < len(x))
    return mixed


def restricted(fold: Fold, keys: list[tuple[str, str]]) -> Fold:
    """``fold`` with only the agents ``keys``, in ``fold``'s order."""
    out = Fold(None, fold.belief)
    for key, state in fold.agents.items():
        if key in keys:
            out.attach(state)
    return out


def test_a_set_of_streams_equals_a_full_replay_restricted_to_them(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(five_streams())
        full = replay(log, use_snapshots=False).fold
        assert len(full.agents) == 5
        memory = InMemoryRecorder()
        memory.append([s.event for s in log.read()])
        for keys in (
            [("run3", "ag0"), ("run1", "ag1")],  # not in the log's order
            [("run4", "ag1")],  # one stream: read while it is folded, where that applies
            [("run0", "ag0"), ("run2", "ag2"), ("nope", "ag0")],  # a stream not in the log
        ):
            wanted = restricted(full, keys)
            rows = sum((s.event.run, s.event.agent) in keys for s in log.read())
            for kw in ({}, {"overlap": False}, {"vectorized": False}):
                got = replay(log, streams=keys, **kw)
                assert list(got.fold.agents) == list(wanted.agents), (keys, kw)
                assert got.folded == rows  # only those streams' rows were read
                same_model(got.fold, wanted)
            same_model(replay(memory, streams=keys).fold, wanted)
        # with run / agent: the streams among both; none: an empty fold
        both = replay(log, streams=[("run0", "ag0"), ("run2", "ag2")], agent="ag0")
        same_model(both.fold, restricted(full, [("run0", "ag0")]))
        assert replay(log, streams=[]).fold.agents == {}
        with pytest.raises(ValueError, match="streams"):
            replay(log, streams=[("run0", "ag0")], save=True)
