"""The archive: sealed events in segment files read with the live rows as one log (replay,
verify, belief, export, info), checked on every read, moved all or nothing."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from sct_model.belief import BeliefConfig
from sct_model.events import ActionEvent, EndEvent, Event, ObsEvent
from sensorimotor.cli.log import archive_main, info_main
from sensorimotor.cli.main import main
from sensorimotor.services.ownership import FileLock
from sensorimotor.services.start import start
from sensorimotor.store import archiving, logslice
from sensorimotor.store import log as log_module
from sensorimotor.store.archive import segments, verify_archive
from sensorimotor.store.archiving import Retention, archive
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import write_pages
from sensorimotor.store.log import SqlLog
from sensorimotor.store.logslice import read_pages
from sensorimotor.store.mcap import write_mcap_pages
from sensorimotor.store.replay import replay
from tests.synthetic import decided_events, walk_events


def mixed() -> list[Event]:
    """An ended run of decided actions, an ended walk with objects and labels, and a run of
    another agent that goes on (no end), interleaved as two writers would store them."""
    done = decided_events(400, run="done", agent="a", episode=60)
    walk = list(walk_events(300, run="walk", agent="b", episode=70, label_obs=True, seed=3))
    going = decided_events(300, run="going", agent="c", episode=80, seed=9)
    out: list[Event] = []
    for i in range(max(map(len, (done, walk, going)))):
        out.extend(x[i] for x in (done, walk, going) if i < len(x))
    return [*out, _end("done", "a")]


def _end(run: str, agent: str) -> Event:
    return EndEvent(run=run, agent=agent)


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield str(tmp_path / "log.db")
    else:
        yield request.getfixturevalue("pg_url")


def _folder(db: str, tmp_path: Path) -> str | None:
    return None if "://" not in db else str(tmp_path / "pg-archive")


def written(db: str) -> None:
    with SqlLog.open(db) as log:
        log.append(mixed())


def replays(log: SqlLog) -> dict[str, Any]:
    """What must not change: belief and SMC counts by columns, the verify share, another
    set of history lengths with a belief setting."""
    plain = replay(log, use_snapshots=False)
    verified = replay(log, verify=True)
    other = replay(
        log, histories=(1, 2, 3, 4), belief=BeliefConfig("bayes", hazard=0.05), use_snapshots=False
    )
    return {
        "plain": plain.fold.summary(),
        "plain_tables": _tables(plain.fold),
        "verify": verified.fold.verify_stats(),
        "verify_summary": verified.fold.summary(),
        "other": other.fold.summary(),
        "belief": {str(k): s.belief_values(1) for k, s in _models(other.fold)},
    }


def _models(fold: Any) -> list[tuple[Any, Any]]:
    return [(key, state.model) for key, state in sorted(fold.agents.items())]


def _tables(fold: Any) -> dict[str, Any]:
    out = {}
    for key, m in _models(fold):
        for h in m.histories:
            t = m.smc_table(h, None)
            out[f"{key}/{h}"] = {name: np.asarray(v).tolist() for name, v in t.items()}
    return out


def exports(log: SqlLog) -> tuple[str, bytes]:
    lines = io.StringIO()
    write_pages(read_pages(log), lines)
    mcap = io.BytesIO()
    write_mcap_pages(read_pages(log), mcap)
    return lines.getvalue(), mcap.getvalue()


def test_archive_then_replay_and_export_equal_before(
    db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(archiving, "SEGMENT_EVENTS", 700)  # a few segments, read one by one
    written(db)
    with SqlLog.open(db) as log:
        before, exported = replays(log), exports(log)
        last = log.last_seq()
        report = archive(log, Retention(keep_events=150), folder=_folder(db, tmp_path))
        assert report.moved > 0 and report.boundary < last and len(report.segments) >= 3
        with log.read_tx() as conn:
            assert conn.exec_driver_sql("SELECT min(seq) FROM sct_events").scalar() == (
                report.boundary + 1
            )
        assert replays(log) == before
        assert exports(log) == exported
        assert [s.seq for s in log.read(report.boundary - 5)][:7] == list(
            range(report.boundary - 4, report.boundary + 3)
        )
        assert verify_archive(log) == []
    info = info_main(db, check=True)
    assert info["archive_check"] == [] and info["refused"] == []
    assert info["events"] == last and info["archive"]["events"] == report.moved


def test_an_archive_keeps_the_tail_of_a_run_that_goes_on(tmp_path: Path) -> None:
    """Everything may go but the last event of a run without an end (its writer reads its
    position and episode there) and the log's last event; the writer then goes on."""
    db = str(tmp_path / "log.db")
    events = mixed()
    going = [e for e in events if e.run == "going"]
    with SqlLog.open(db) as log:
        log.append([e for e in events if e.run != "going"])
        log.append(going[:-1])
        tail = log.last_seq()
        report = archive(log, Retention(before=10**9))
        assert report.boundary == tail - 1  # the open run's last event stays
        writer = FoldWriter(log, seen=tail)
        writer.append(going[-1:])  # its expected position is the live tail's
        assert replay(log, use_snapshots=False).fold.summary() == _fold_of(events).summary()


def _fold_of(events: list[Event]) -> Any:
    from sct_model.fold import Fold

    fold = Fold()
    order = [e for e in events if e.run != "going"] + [e for e in events if e.run == "going"]
    for e in order:
        fold.apply(e)
    return fold


def test_archives_go_on_from_their_boundary_and_folding_starts_at_its_snapshot(
    tmp_path: Path,
) -> None:
    db = str(tmp_path / "log.db")
    written(db)
    with SqlLog.open(db) as log:
        before = replay(log, use_snapshots=False).fold.summary()
        first = archive(log, Retention(keep_events=900))
        second = archive(log, Retention(keep_events=200))
        assert second.boundary > first.boundary and len(second.segments) == 1
        with log.read_tx() as conn:
            found = segments(conn)
        assert [s.first_seq for s in found] == [1, first.boundary + 1]
        assert archive(log, Retention(keep_events=200)).moved == 0  # nothing new
        started = replay(log)  # from the boundary's snapshot: reads no segment
        assert started.snapshot_seq is not None and started.snapshot_seq >= second.boundary
        assert started.fold.summary() == before


def _tamper(path: Path, how: str) -> None:
    if how == "byte":
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    elif how == "removed":
        path.unlink()
    else:
        path.write_bytes(path.read_bytes()[:-100])


@pytest.mark.parametrize(
    ("how", "said"),
    [("byte", "was altered"), ("removed", "is missing"), ("truncated", "truncated")],
)
def test_a_damaged_segment_is_named_by_every_reader(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], how: str, said: str
) -> None:
    db = str(tmp_path / "log.db")
    written(db)
    with SqlLog.open(db) as log:
        archive(log, Retention(keep_events=300))
    (segment,) = sorted((tmp_path / "log.db.archive").glob("seg-*.mcap"))
    _tamper(segment, how)
    assert main(["log", "info", "--db", db, "--check"]) == 1
    out = capsys.readouterr().out
    assert segment.name in out.replace("\n", "") and said in out.replace("\n", " ")
    with SqlLog.open(db, readonly=True) as log:
        with pytest.raises(LogError, match=f"{segment.name}.*{said}"):
            replay(log, use_snapshots=False)
        with pytest.raises(LogError, match=segment.name):
            list(log.read())
        with pytest.raises(LogError, match=segment.name):
            exports(log)
    assert main(["replay", "--db", db, "--verify"]) == 2
    assert segment.name in capsys.readouterr().err


def test_a_crash_between_the_segment_and_its_commit_loses_nothing(tmp_path: Path) -> None:
    """The segment file is written and fsynced, then the process dies before the transaction
    that records it and deletes the rows commits: every event is still in the database, the
    file no row names is not read, and the next archive removes it and goes through."""
    db = str(tmp_path / "log.db")
    written(db)
    with SqlLog.open(db) as log:
        before = replay(log, use_snapshots=False).fold.summary()
        n = log.last_seq()
    crash = (
        "import os, sys\n"
        "from sensorimotor.store.log import SqlLog\n"
        "from sensorimotor.store.archiving import Retention, archive\n"
        "with SqlLog.open(sys.argv[1]) as log:\n"
        "    archive(log, Retention(keep_events=100), before_commit=lambda p: os._exit(9))\n"
    )
    done = subprocess.run([sys.executable, "-c", crash, db], check=False, timeout=120)
    assert done.returncode == 9
    orphans = list((tmp_path / "log.db.archive").glob("seg-*.mcap"))
    assert len(orphans) == 1  # written, never recorded
    with SqlLog.open(db) as log:
        with log.read_tx() as conn:
            assert segments(conn) == []
            live = conn.exec_driver_sql("SELECT count(*) FROM sct_events").scalar()
        assert live == n and len(list(log.read())) == n
        assert replay(log, use_snapshots=False).fold.summary() == before
        report = archive(log, Retention(keep_events=100))
        assert report.moved > 0 and replay(log, use_snapshots=False).fold.summary() == before
    files = sorted(p.name for p in (tmp_path / "log.db.archive").iterdir())
    assert files == report.segments  # the orphan is gone


def test_a_failed_commit_removes_the_segment_and_keeps_the_rows(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    written(db)

    def fail(_path: Path) -> None:
        raise OSError("the disk went away")

    with SqlLog.open(db) as log:
        n = log.last_seq()
        with pytest.raises(OSError, match="went away"):
            archive(log, Retention(keep_events=100), before_commit=fail)
        assert list((tmp_path / "log.db.archive").iterdir()) == []
        assert len(list(log.read())) == n


def test_the_database_still_refuses_deleting_live_rows_and_updates(db: str, tmp_path: Path) -> None:
    written(db)
    with SqlLog.open(db) as log:
        report = archive(log, Retention(keep_events=100), folder=_folder(db, tmp_path))
        for sql in (
            f"DELETE FROM sct_events WHERE seq = {report.boundary + 1}",
            f"UPDATE sct_events SET x = 0 WHERE seq = {report.boundary + 1}",
        ):
            with pytest.raises(DBAPIError, match="append-only"), log.write_tx() as conn:
                conn.execute(text(sql))


def test_archive_beside_a_running_service_is_refused(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    written(db)
    with FileLock(db, "serve-7"), pytest.raises(LogError, match=r"serve-7.*retain-days"):
        archive_main(db, keep_events=10)
    assert archive_main(db, keep_events=10)["moved"] > 0  # with the service gone


def test_the_cli_archives_and_names_bad_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = str(tmp_path / "log.db")
    written(db)
    with pytest.raises(SystemExit) as usage:
        main(["log", "archive", "--db", db, "--keep-days", "-1"])
    assert usage.value.code == 2 and "--keep-days" in capsys.readouterr().err
    assert main(["log", "archive", "--db", db, "--keep-days", "0", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["moved"] > 0 and result["segments"]
    assert main(["log", "info", "--db", db]) == 0
    assert "archive:" in capsys.readouterr().out


def test_keep_days_finds_the_boundary_by_commit_time(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    events = mixed()
    with SqlLog.open(db) as log:
        log.append(events[:500])
        with log.write_tx() as conn:  # as if these were stored two days ago
            conn.exec_driver_sql("DROP TRIGGER sct_events_no_update")
            conn.exec_driver_sql("UPDATE sct_events SET at = at - 2 * 86400000")
        log.append(events[500:])
        report = archive(log, Retention(keep_days=1))
        assert report.boundary == 500


def test_obs_payloads_and_labels_round_trip(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    raws = [(1.5, 2.25), (1e-07, -0.0, 123456789.125, None, 14.18862458350125), (3.0,)]
    obs = [
        ObsEvent(run="p", agent="p", t=t, s=1, object="can 1.5", raw=raw, mask=(True, False))
        for t, raw in enumerate(raws)
    ]
    with SqlLog.open(db) as log:
        log.append([*walk_events(3, run="p", agent="p", end=False)][:2] + obs[:1])
        log.append([ActionEvent(run="p", agent="p", t=0, a=1, episode=1), *obs[1:2]])
        log.append([ActionEvent(run="p", agent="p", t=1, a=1, episode=1), *obs[2:]])
        log.append([_end("p", "p")])
        before = [s.event for s in log.read()]
        texts = [tuple(row) for page in read_pages(log) for row in page.rows]
        archive(log, Retention(keep_events=0))
        assert [s.event for s in log.read()] == before
        assert [tuple(row) for page in read_pages(log) for row in page.rows] == texts
        assert os.path.isdir(tmp_path / "log.db.archive")


def test_a_service_starts_an_archived_run_that_goes_on_from_its_snapshot(tmp_path: Path) -> None:
    """The serve's start folds the latest run of each agent: from the latest snapshot, not
    from the archive's first event."""
    db = str(tmp_path / "log.db")
    events = decided_events(2000, run="long", agent="robot", episode=500)
    with SqlLog.open(db) as log:
        log.append(events[:-200])
        archive(log, Retention(keep_events=100))  # its snapshot is at the boundary
        log.append(events[-200:])
        begun = start(log)
        assert begun.result.folded <= 100 + 200
        assert begun.result.fold.summary()["agents"] == _fold_of(events).summary()["agents"]


def test_the_monitor_plays_archive_and_live_as_one_log(tmp_path: Path) -> None:
    from sensorimotor.cli.monitor.replay import final_state, load_times

    db = str(tmp_path / "log.db")
    written(db)
    with SqlLog.open(db) as log:
        times = load_times(log, None, "b")
        state = final_state(log, "b")
        archive(log, Retention(keep_events=100))
        assert load_times(log, None, "b") == times
        again = final_state(log, "b")
        assert again.replay is not None and state.replay is not None
        assert again.replay.seq == state.replay.seq
        view, before = again.agents["b"], state.agents["b"]
        assert (view.events, view.steps_seen, view.rewards_seen, view.t) == (
            before.events,
            before.steps_seen,
            before.rewards_seen,
            before.t,
        )


def test_a_postgresql_log_names_its_archive_folder_once(pg_url: str, tmp_path: Path) -> None:
    written(pg_url)
    with SqlLog.open(pg_url) as log:
        with pytest.raises(LogError, match="--archive-dir"):
            archive(log, Retention(keep_events=500))
        with log.read_tx() as conn:  # refused before anything changed
            assert conn.exec_driver_sql("SELECT count(*) FROM sct_events").scalar() == len(mixed())
        archive(log, Retention(keep_events=500), folder=tmp_path / "a")
        report = archive(log, Retention(keep_events=100))  # recorded: found again
        assert report.folder == str((tmp_path / "a").resolve()) and report.moved > 0
        with pytest.raises(LogError, match="the log records it"):
            archive(log, Retention(keep_events=50), folder=tmp_path / "b")


def test_a_reader_under_way_while_an_archive_commits_misses_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A read in pages (SqlLog.read, read_pages) goes on from where it was: rows it has not
    read yet and that an archive moved meanwhile come from their segment, once."""
    monkeypatch.setattr(log_module, "READ_PAGE", 100)
    monkeypatch.setattr(logslice, "READ_PAGE", 100)
    db = str(tmp_path / "log.db")
    written(db)
    with SqlLog.open(db) as log, SqlLog.open(db) as other:
        whole = [s.seq for s in log.read()]
        reading = log.read()
        pages = read_pages(log)
        head = [next(reading).seq for _ in range(150)]
        first = next(pages)
        archive(other, Retention(keep_events=100))
        assert head + [s.seq for s in reading] == whole
        rows = [row[0] for row in first.rows] + [row[0] for p in pages for row in p.rows]
        assert rows == whole


def test_a_read_of_some_streams_opens_only_the_segments_that_hold_them(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    first = decided_events(200, run="first", agent="a")
    second = decided_events(200, run="second", agent="b")
    with SqlLog.open(db) as log:
        log.append([*first, _end("first", "a")])
        archive(log, Retention(before=log.last_seq() + 1))  # "first" but its end (the last)
        log.append(second)
        archive(log, Retention(keep_events=10))
        with log.read_tx() as conn:
            one, _two = segments(conn)
        (tmp_path / "log.db.archive" / one.file).unlink()
        assert [s.event for s in log.read(run="second")] == second  # not in the lost file
        with pytest.raises(LogError, match=f"{one.file}.*is missing"):
            list(log.read(run="first"))
