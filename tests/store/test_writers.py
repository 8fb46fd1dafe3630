"""Two writers, one truth (issue 24, measured cases 1-3): every writer appends under one
discipline (the stream positions it expects, checked under the write lock in the append's
transaction), a writer beside a running one is refused or folded, never both stored and
ignored, and a snapshot never hides a row."""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, EndEvent, Event, ObsEvent, RunEvent
from sct_model.fold import Fold
from sensorimotor.cli.log import import_main
from sensorimotor.services.ownership import FileLock
from sensorimotor.store import schema
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.errors import ConcurrencyConflict, LogError
from sensorimotor.store.jsonl import import_jsonl, write_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import NO_STREAM, InMemoryRecorder, Recorder
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import list_snapshots, save_snapshot
from tests.store.conftest import Backend


def start(run: str, agent: str = "a") -> RunEvent:
    return RunEvent(
        run=run, agent=agent, world="w", n_actions=3, n_sensors=4, histories=(1, 2), seed=5
    )


def steps(run: str, first: int, last: int, s: int = 1, agent: str = "a") -> list[Event]:
    """obs(first) and, for each t in first..last-1, action(t) and obs(t+1)."""
    out: list[Event] = [ObsEvent(run=run, agent=agent, t=first, s=s)]
    for t in range(first, last):
        out.append(ActionEvent(run=run, agent=agent, t=t, a=t % 3, mode="explore"))
        out.append(ObsEvent(run=run, agent=agent, t=t + 1, s=(s + t) % 4))
    return out


def jsonl(path: Path, events: list[Event]) -> str:
    with path.open("w", encoding="utf-8") as fh:
        write_jsonl(events, fh)
    return str(path)


def folds_strictly(log: SqlLog) -> Fold:
    return replay(log, strict=True, use_snapshots=False, progress=False).fold


# -- the discipline of Recorder.append ---------------------------------------------------
class TestExpectedPositions:
    def test_an_append_names_its_streams_positions(self, backend: Backend) -> None:
        rec = backend.recorder()
        first = rec.append([start("r")], expected={("r", "a"): NO_STREAM})
        at = first.positions[("r", "a")]
        assert at == first.last_seq
        more = rec.append(steps("r", 0, 2), expected={("r", "a"): at})
        assert more.positions[("r", "a")] == more.last_seq
        assert more.preceding == first.last_seq
        with pytest.raises(ConcurrencyConflict, match="expected seq 1") as caught:
            rec.append(steps("r", 2, 3), expected={("r", "a"): at})  # stale
        assert caught.value.conflicts == {("r", "a"): (at, more.last_seq)}
        assert caught.value.last_seq == more.last_seq
        assert rec.last_seq() == more.last_seq  # nothing stored
        with pytest.raises(ConcurrencyConflict, match="expected no event"):
            rec.append([start("r")], expected={("r", "a"): NO_STREAM})
        with pytest.raises(ValueError, match="names no expected position"):
            rec.append([start("s")], expected={("r", "a"): more.last_seq})
        # a position of another stream is checked too (what the writer's check relied on)
        with pytest.raises(ConcurrencyConflict):
            rec.append([start("s")], expected={("s", "a"): NO_STREAM, ("r", "a"): at})
        ok = rec.append([start("s")], expected={("s", "a"): 0, ("r", "a"): more.last_seq})
        assert ok.positions == {("s", "a"): ok.last_seq, ("r", "a"): more.last_seq}

    def test_the_positions_of_a_batch_of_several_streams(self, backend: Backend) -> None:
        rec = backend.recorder()
        batch = [start("r"), start("q"), *steps("r", 0, 3), *steps("q", 0, 1)]
        receipt = rec.append(batch)
        stored = list(rec.read())
        last = {(s.event.run, s.event.agent): s.seq for s in stored}
        assert dict(receipt.positions) == last
        again = rec.append(batch)  # all duplicates: nothing moves
        assert (again.stored, dict(again.positions)) == (0, last)

    def test_a_writer_that_went_on_after_another_is_not_mistaken(self, sql_db: str) -> None:
        """The episode count a log caches for a stream is reloaded once another writer has
        moved it (the discipline: the writer read the other's rows and names them)."""
        with SqlLog.open(sql_db) as one, SqlLog.open(sql_db) as two:
            at = one.append([start("r"), *steps("r", 0, 1)]).last_seq  # episode 1
            moved = two.append(steps("r", 0, 0, s=2), expected={("r", "a"): at})  # episode 2
            assert moved.stored == 1
            receipt = one.append(steps("r", 0, 1, s=2)[1:], expected={("r", "a"): moved.last_seq})
            assert receipt.stored == 2
            with one.read_tx() as conn:
                eps = [
                    int(e)
                    for (e,) in conn.exec_driver_sql("SELECT ep FROM sct_events ORDER BY seq")
                ]
            assert eps == [0, 1, 1, 1, 2, 2, 2]  # the action and obs fall into episode 2


def test_concurrent_appends_of_one_position_one_wins(sql_db: str) -> None:
    """The check and the append are one transaction under the write lock: of many writers
    that expect the same position, exactly one stores."""
    with SqlLog.open(sql_db) as log:
        at = log.append([start("r"), *steps("r", 0, 1)]).last_seq
    outcomes: list[str] = []
    gate = threading.Barrier(4)

    def write(s: int) -> None:
        with SqlLog.open(sql_db) as mine:
            gate.wait()
            try:
                mine.append(steps("r", 1, 2, s=s)[1:], expected={("r", "a"): at})
                outcomes.append("stored")
            except ConcurrencyConflict:
                outcomes.append("conflict")

    threads = [threading.Thread(target=write, args=(s,)) for s in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(outcomes) == ["conflict"] * 3 + ["stored"]
    with SqlLog.open(sql_db) as log:
        assert log.last_seq() == at + 2
        folds_strictly(log)


# -- measured case 2: two concurrent imports of conflicting continuations ---------------
def test_an_import_that_read_a_stream_before_another_moved_it_is_refused(
    tmp_path: Path, sql_db: str
) -> None:
    """The import checked its continuation against the stream as it read it; another
    import moved the stream meanwhile: its append conflicts, it checks anew against what
    is stored now, and refuses (nothing stored); the log folds."""
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 3)])
    with SqlLog.open(sql_db) as a_log, SqlLog.open(sql_db) as b_log:
        a, b = CheckedLog(a_log), CheckedLog(b_log)
        a.admit([start("r")])  # A reads the stream (t = 3) ...
        a.undo()
        b.append(steps("r", 3, 6, s=2)[1:])  # ... B continues it ...
        with pytest.raises(Refused, match=r"does not follow|needs"):
            a.append(steps("r", 3, 6, s=3)[1:])  # ... then A's other continuation
        assert a_log.last_seq() == 1 + 7 + 6
        folds_strictly(a_log)


def test_two_concurrent_imports_of_conflicting_continuations(tmp_path: Path, sql_db: str) -> None:
    """Measured: 6 of 6 rounds both were accepted and the log no longer folded."""
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 3)])
    for round_ in range(6):
        with SqlLog.open(sql_db) as log:
            t = folds_strictly(log).position("r", "a").t
        files = [
            jsonl(tmp_path / f"{round_}-{i}.jsonl", [start("r"), *steps("r", t, t + 40, s=i)[1:]])
            for i in range(2)
        ]
        outcomes: list[str] = []
        gate = threading.Barrier(2)
        threads = [
            threading.Thread(target=_import_one, args=(sql_db, f, gate, outcomes)) for f in files
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        assert sorted(o.split(":")[0] for o in outcomes) == ["imported", "refused"], outcomes
        with SqlLog.open(sql_db) as log:
            assert folds_strictly(log).position("r", "a").t == t + 40


def _import_one(db: str, path: str, gate: threading.Barrier, outcomes: list[str]) -> None:
    with SqlLog.open(db) as mine:
        gate.wait()
        try:
            import_jsonl(mine, path)
            outcomes.append("imported")
        except LogError as exc:
            outcomes.append(f"refused: {exc}")


def test_a_cli_import_beside_another_cli_import_holds_the_log(tmp_path: Path) -> None:
    """On SQLite `sct log import` holds the one-writer lock of the file while it imports."""
    db = str(tmp_path / "log.db")
    lines = jsonl(tmp_path / "a.jsonl", [start("r")])
    held = pytest.raises(LogError, match=r"being written by service of `sct log import` \(pid")
    with FileLock(db, "of `sct log import`"), held:
        import_main(db, lines)


# -- measured case 1: a second writer beside `sct serve` --------------------------------
def test_an_import_into_a_log_a_service_holds_is_refused_with_its_pid(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    with SqlLog.open(str(db)) as log:
        log.append([start("live"), *steps("live", 0, 5)])
    lines = jsonl(tmp_path / "end.jsonl", [start("live"), EndEvent(run="live", agent="a")])
    refused = pytest.raises(LogError, match=rf"service abc123 \(pid {os.getpid()}\)")
    with FileLock(db, "abc123"), refused:  # what `sct serve` holds while it serves the file
        import_main(str(db), lines)
    with SqlLog.open(str(db)) as log:
        assert log.last_seq() == 12  # nothing imported
    assert import_main(str(db), lines)["stored"] == 1  # with the service gone, it goes in


def test_the_service_lock_refuses_a_serve_while_an_import_holds_it(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    refused = pytest.raises(LogError, match="already served by service of `sct log import`")
    with FileLock(db, "of `sct log import`"), refused:
        FileLock(db, "serve-1")


class Service:
    """What a running service does with its log, in the write discipline: fold first, then
    append through a FoldWriter; fold what other writers stored."""

    def __init__(self, recorder: Recorder) -> None:
        result = replay(recorder, progress=False)
        self.fold = result.fold
        self.writer = FoldWriter(recorder, seen=result.last_seq)
        self.refused: list[str] = []

    def take(self, events: list[Event]) -> bool:
        for event in events:
            if not self.fold.apply(event):
                return False
        try:
            self.writer.append(events)
        except ConcurrencyConflict as conflict:
            self.writer.reload(self.fold, conflict.conflicts)
            self.catch_up()
            self.refused.append(str(conflict))
            return False
        self.catch_up()
        return True

    def catch_up(self, look: bool = False) -> None:
        for stored in self.writer.others(look=look):
            self.fold.apply(stored.event)


def test_a_service_notices_the_end_another_writer_put_into_its_run(sql_db: str) -> None:
    """Measured: `end` imported into a served run, and the service appended on (86 % of
    the log after the end; the fold refused it)."""
    with SqlLog.open(sql_db) as log, SqlLog.open(sql_db) as other:
        svc = Service(log)
        assert svc.take([start("live"), *steps("live", 0, 3)])
        CheckedLog(other).append([start("live"), EndEvent(run="live", agent="a")])
        assert not svc.take(steps("live", 3, 4)[1:])  # refused: the run has ended
        assert "another writer appended" in svc.refused[0]
        assert svc.fold.position("live", "a").ended  # and folded, not ignored
        assert log.last_seq() == 1 + 7 + 1
        fold = folds_strictly(log)
        assert fold.position("live", "a").ended


def test_a_service_folds_the_runs_other_writers_store_beside_it(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log, SqlLog.open(sql_db) as other:
        svc = Service(log)
        assert svc.take([start("live"), *steps("live", 0, 3)])
        CheckedLog(other).append([start("demo", "d"), *steps("demo", 0, 20, agent="d")])
        assert svc.take(steps("live", 3, 4)[1:])  # another stream: no conflict
        assert svc.fold.position("demo", "d").t == 20  # its rows folded at the append
        CheckedLog(other).append(steps("demo", 20, 25, agent="d")[1:])
        svc.catch_up(look=True)  # before a snapshot: look for more
        assert svc.fold.position("demo", "d").t == 25
        assert svc.writer.seen == log.last_seq()
        replayed = folds_strictly(log)
        assert replayed.summary() == svc.fold.summary()


def test_the_service_positions_follow_a_conflict_in_memory() -> None:
    rec = InMemoryRecorder()
    svc = Service(rec)
    assert svc.take([start("live"), *steps("live", 0, 2)])
    CheckedLog(rec).append(steps("live", 2, 3, s=2)[1:])  # another writer continues it
    assert not svc.take(steps("live", 2, 3, s=3)[1:])
    assert svc.fold.position("live", "a").t == 3
    assert svc.take(steps("live", 3, 4)[1:])  # and goes on from the log's position


# -- measured case 3: a snapshot hides another writer's rows -----------------------------
def test_a_snapshot_tagged_past_another_writers_run_does_not_hide_it(sql_db: str) -> None:
    """Measured: the service tagged its snapshot with the log's last seq, which included a
    run it never folded (an import, or `sct demo --db`): a plain replay, and a restarted
    serve, lost that run."""
    with SqlLog.open(sql_db) as log, SqlLog.open(sql_db) as other:
        fold = Fold()
        mine = [start("live"), *steps("live", 0, 30)]
        fold.apply_all(mine)
        log.append(mine)
        CheckedLog(other).append([start("imported", "b"), *steps("imported", 0, 300, agent="b")])
        save_snapshot(log, fold, log.last_seq())  # the old tag: past the imported run
        result = replay(log, progress=False)
        assert result.snapshot_seq == log.last_seq()  # the snapshot is used, and
        assert result.fold.position("imported", "b").t == 300  # the run is not lost
        assert result.fold.summary() == folds_strictly(log).summary()


def test_a_snapshot_records_what_its_writer_folded(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log, SqlLog.open(sql_db) as other:
        svc = Service(log)
        assert svc.take([start("live"), *steps("live", 0, 10)])
        CheckedLog(other).append(steps("live", 10, 12, s=3)[1:])  # unseen by the service
        positions = svc.writer.positions_for(svc.fold)
        assert positions == {("live", "a"): 22}
        save_snapshot(log, svc.fold, log.last_seq(), positions=positions)
        result = replay(log, progress=False)
        assert result.snapshot_seq == log.last_seq()
        assert result.fold.position("live", "a").t == 12  # the other writer's rows folded
        assert result.fold.summary() == folds_strictly(log).summary()


def test_an_old_snapshot_is_ignored_with_a_warning(
    sql_db: str, caplog: pytest.LogCaptureFixture
) -> None:
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 10)])
        fold = folds_strictly(log)
        save_snapshot(log, fold, log.last_seq())
        with log.write_tx(lock_events=False) as conn:  # as written before positions
            conn.execute(schema.snapshot_positions.delete())
        assert len(list_snapshots(log)) == 1
        with caplog.at_level(logging.WARNING, logger="sct.store"):
            result = replay(log, progress=False)
        assert result.snapshot_seq is None
        assert "1 snapshot(s) written before snapshots recorded the position" in caplog.text
        assert result.fold.summary() == fold.summary()


def test_a_snapshot_positions_row_is_json_of_the_streams(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 2), start("q")])
        snap = save_snapshot(log, folds_strictly(log), log.last_seq())
        with log.read_tx() as conn:
            table = schema.snapshot_positions
            text = conn.execute(
                table.select().with_only_columns(table.c.positions).where(table.c.snapshot == snap)
            ).scalar_one()
        assert json.loads(text) == {"v": 1, "streams": [["q", "a", 7], ["r", "a", 6]]}


def test_an_import_beside_a_running_sct_serve_is_refused(tmp_path: Path) -> None:
    """Measured case 1 with a real `sct serve` on the file: the two lines of a live run (its
    `run` line and an `end`) are refused, naming the service and its pid; the log folds and
    goes on; with the service stopped, the import goes in."""
    from sensorimotor.services.bus import BusSettings
    from sensorimotor.services.daemon import ServeSettings
    from sensorimotor.services.daemon import main as serve
    from tests.services.test_verify_logs import free_endpoint

    db = str(tmp_path / "log.db")
    with SqlLog.open(db) as log:
        log.append([start("live"), *steps("live", 0, 5)])
    lines = jsonl(tmp_path / "end.jsonl", [start("live"), EndEvent(run="live", agent="a")])
    up, stop = threading.Event(), threading.Event()
    outcome: list[str] = []

    def ready(_service: object) -> None:
        up.set()

    def with_serve() -> None:
        code = serve(ServeSettings(db=db, bus=BusSettings(listen=(free_endpoint(),))), stop, ready)
        outcome.append(f"exit {code}")

    runner = threading.Thread(target=with_serve)
    runner.start()
    try:
        assert up.wait(60), outcome
        pattern = rf"being written by service \w+ \(pid {os.getpid()}\): stop it"
        with pytest.raises(LogError, match=pattern):
            import_main(db, lines)
    finally:
        stop.set()
        runner.join(60)
    assert outcome == ["exit 0"]
    with SqlLog.open(db) as log:
        assert not folds_strictly(log).position("live", "a").ended
    assert import_main(db, lines)["stored"] == 1


def test_an_import_of_an_agent_a_shard_owns_is_refused(tmp_path: Path, pg_url: str) -> None:
    """On PostgreSQL a service is one shard of many and owns agents by advisory lock: an
    import of an agent a shard owns is refused, naming the shard; other agents go in."""
    from sensorimotor.services.ownership import AdvisoryLocks

    with SqlLog.open(pg_url) as log:
        log.append([start("live"), *steps("live", 0, 3)])
    lines = jsonl(tmp_path / "end.jsonl", [start("live"), EndEvent(run="live", agent="a")])
    other = jsonl(tmp_path / "other.jsonl", [start("else", "b")])
    with SqlLog.open(pg_url) as shard_log:
        shard = AdvisoryLocks(shard_log, "shard-7", 30)
        assert shard.claim("a")
        with pytest.raises(LogError, match=r"'a' by service shard-7"):
            import_main(pg_url, lines)
        assert import_main(pg_url, other)["stored"] == 1
    assert import_main(pg_url, lines)["stored"] == 1  # the shard let it go


def test_a_burst_of_several_agents_loses_only_the_moved_stream(sql_db: str) -> None:
    """A service's burst holds the events of many agents in one append: where another
    writer moved one of its streams, that stream's events are not stored (and the fold
    holds it as the log has it), the others' are."""
    with SqlLog.open(sql_db) as log, SqlLog.open(sql_db) as other:
        result = replay(log, progress=False)
        fold, writer = result.fold, FoldWriter(log, seen=result.last_seq)
        first = [start("r"), *steps("r", 0, 2), start("q", "b"), *steps("q", 0, 2, agent="b")]
        fold.apply_all(first)
        receipt, moved = writer.append_folded(fold, first)
        assert (receipt.stored, moved) == (len(first), set())
        CheckedLog(other).append([start("r"), EndEvent(run="r", agent="a")])
        burst = [*steps("r", 2, 3)[1:], *steps("q", 2, 3, agent="b")[1:]]
        fold.apply_all(burst)
        receipt, moved = writer.append_folded(fold, burst)
        assert moved == {("r", "a")} and receipt.stored == 2
        assert fold.position("r", "a").ended and fold.position("r", "a").t == 2
        assert list(writer.others()) == []  # the end came back by the reload
        assert fold.summary()["agents"] == folds_strictly(log).summary()["agents"]


def test_a_log_made_before_the_discipline_gets_its_stream_index(sql_db: str) -> None:
    """A log written by an older sct lacks the stream index and the snapshot positions: the
    first append makes the index, the first snapshot the table; reading needs neither."""
    with SqlLog.open(sql_db) as log:
        log.append([start("r"), *steps("r", 0, 2)])
        with log.write_tx() as conn:
            conn.exec_driver_sql(f"DROP INDEX {schema.STREAM_INDEX}")
            conn.exec_driver_sql("DROP TABLE sct_snapshot_positions")
    with SqlLog.open(sql_db) as log:
        assert replay(log, progress=False).fold.position("r", "a").t == 2  # no snapshot table
        with log.read_tx() as conn:
            assert not schema.has_stream_index(conn)
        at = log.last_seq()
        log.append(steps("r", 2, 3)[1:], expected={("r", "a"): at})
        with log.read_tx() as conn:
            assert schema.has_stream_index(conn)
        save_snapshot(log, folds_strictly(log), log.last_seq())
        assert replay(log, progress=False).snapshot_seq == log.last_seq()


def test_a_shard_adopts_the_streams_it_loads(pg_url: str) -> None:
    """A shard starts with an empty fold, seen at the log's end, and loads an agent from the
    log when it takes it: from then on its appends name that agent's positions."""
    with SqlLog.open(pg_url) as log, SqlLog.open(pg_url) as other:
        CheckedLog(other).append([start("r"), *steps("r", 0, 4)])
        writer = FoldWriter(log, seen=log.last_seq(), follows=lambda s: s[1] == "a")
        upto = log.last_seq()
        fold = replay(log, run="r", agent="a", upto=upto, progress=False).fold
        writer.adopt([("r", "a")], upto)
        more = steps("r", 4, 5)[1:]
        fold.apply_all(more)
        assert writer.append(more).stored == 2
        CheckedLog(other).append([start("q", "b")])  # another shard's agent: not followed
        assert writer.append(steps("r", 5, 6)[1:]).stored == 2 and writer.behind()
        assert list(writer.others()) == []


def test_a_reload_keeps_the_folds_event_count_as_a_replay_has_it(backend: Backend) -> None:
    """``FoldWriter.reload`` replaces the refused streams by the log's, and the fold's count
    of events with them: the fold then says what a replay of the log says, count included."""
    rec = backend.recorder()
    other = backend.recorder() if backend.shared else rec
    fold = Fold()
    writer = FoldWriter(rec)
    mine = [start("r"), *steps("r", 0, 4), start("q", "b"), *steps("q", 0, 2, agent="b")]
    fold.apply_all(mine)
    writer.append(mine)
    CheckedLog(other).append([start("r"), *steps("r", 4, 6, s=2)[1:]])  # moves r, 4 events
    refused = steps("r", 4, 7, s=3)[1:]  # 6 events the log refuses
    fold.apply_all(refused)
    with pytest.raises(ConcurrencyConflict) as caught:
        writer.append(refused)
    writer.reload(fold, caught.value.conflicts)
    assert list(writer.others()) == []  # the reload brought r back as the log has it
    replayed = replay(rec, use_snapshots=False, progress=False).fold
    assert fold.events == replayed.events == len(mine) + 4
    assert fold.summary() == replayed.summary()
    # and a burst: only the moved stream's events leave the count
    CheckedLog(other).append([start("q", "b"), EndEvent(run="q", agent="b")])
    burst = [*steps("r", 6, 7)[1:], *steps("q", 2, 3, agent="b")[1:]]
    fold.apply_all(burst)
    receipt, moved = writer.append_folded(fold, burst)
    assert moved == {("q", "b")} and receipt.stored == 2
    replayed = replay(rec, use_snapshots=False, progress=False).fold
    assert fold.events == replayed.events
    assert fold.summary() == replayed.summary()
