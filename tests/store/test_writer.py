"""The batched writer: acknowledgement after commit, batching, isolation, closing; and the
throughput and latency the service relies on."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from sct_model.events import Event, ObsEvent
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.writer import BatchWriter, WriterClosed
from tests.store.test_recorder_contract import episode, run_event
from tests.waiting import CEILING_S


def steps(n: int, run: str = "r1", agent: str = "a1", start: int = 0) -> list[Event]:
    return [ObsEvent(run=run, agent=agent, t=start + i, s=(start + i) % 4) for i in range(n)]


def count(path: Path) -> int:
    with SqlLog.open(str(path), create=False) as log:
        return sum(1 for _ in log.read())


def test_acknowledged_means_committed(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    with BatchWriter(lambda: SqlLog.open(str(path)), max_delay=0.05) as writer:
        receipt = writer.append([run_event(), *episode()])
        assert receipt.stored == 11
        assert count(path) == 11  # another connection sees it: committed


def test_submissions_are_batched_in_order(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    events = steps(2000)
    with BatchWriter(lambda: SqlLog.open(str(path)), max_batch=400, max_delay=0.05) as w:
        tickets = [w.submit([e]) for e in events]
        receipts = [t.result(timeout=CEILING_S) for t in tickets]
        assert 5 <= w.commits <= 60
    assert sum(r.stored for r in {id(r): r for r in receipts}.values()) == 2000
    with SqlLog.open(str(path), create=False) as log:
        assert [s.event for s in log.read()] == events


def test_one_bad_submission_fails_alone(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    with BatchWriter(lambda: SqlLog.open(str(path)), max_delay=0.2) as w:
        good1 = w.submit(steps(3))
        bad = w.submit([run_event("r9", "x", unserializable=object())])
        good2 = w.submit(steps(3, start=3))
        assert good1.result(timeout=CEILING_S).stored == 3
        assert good2.result(timeout=CEILING_S).stored == 3
        with pytest.raises(LogError, match="JSON"):
            bad.result(timeout=CEILING_S)
    assert count(path) == 6


def test_close_flushes_and_is_idempotent(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    w = BatchWriter(lambda: SqlLog.open(str(path)), max_delay=1.0)
    ticket = w.submit(steps(5))
    w.close()  # does not wait out max_delay
    assert ticket.done() and ticket.result().stored == 5
    w.close()
    with pytest.raises(WriterClosed):
        w.submit(steps(1))
    assert count(path) == 5


def test_flush_waits_for_everything_before(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    with BatchWriter(lambda: SqlLog.open(str(path)), max_delay=5.0) as w:
        tickets = [w.submit(steps(1, start=i)) for i in range(50)]
        t0 = time.monotonic()
        w.flush()  # commits now, without waiting out max_delay
        assert time.monotonic() - t0 < 2.0
        assert all(t.done() for t in tickets)
        assert count(path) == 50


def test_opening_error_reaches_the_caller(tmp_path: Path) -> None:
    path = tmp_path / "not-a-log.db"
    path.write_text("plain text")
    with pytest.raises(LogError, match="not an SQLite database"):
        BatchWriter(lambda: SqlLog.open(str(path)))


def test_many_producers(tmp_path: Path) -> None:
    path = tmp_path / "log.db"
    with BatchWriter(lambda: SqlLog.open(str(path)), max_delay=0.002) as w:

        def produce(agent: str) -> None:
            for i in range(300):
                w.submit(steps(1, agent=agent, start=i))

        threads = [threading.Thread(target=produce, args=(f"a{k}",)) for k in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        w.flush()
    with SqlLog.open(str(path), create=False) as log:
        stored = [s.event for s in log.read()]
    assert len(stored) == 1200
    for k in range(4):
        mine = [e for e in stored if e.agent == f"a{k}"]
        assert mine == steps(300, agent=f"a{k}")


# The rates (events/s of the batched writer, the median of one append and commit) are
# measured by bench/bench_store.py, not asserted here: a timed test fails on a busy machine.
def test_batched_writer_groups_one_event_submissions_into_few_commits(tmp_path: Path) -> None:
    events = steps(20_000)
    path = tmp_path / "grouped.db"
    SqlLog.open(str(path)).close()
    with BatchWriter(lambda: SqlLog.open(str(path))) as w:
        last = None
        for e in events:  # one event per submission: the hardest case
            last = w.submit([e])
        assert last is not None
        assert last.result(timeout=CEILING_S).last_seq == len(events)
        commits = w.commits
    assert 1 <= commits <= len(events) // 10  # grouped by max_batch / max_delay
    with SqlLog.open(str(path), create=False) as log:
        assert [stored.event for stored in log.read()] == events
