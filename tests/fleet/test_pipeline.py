"""Pipelining: the log thread commits one burst while the worker handles the next, and each
action is still published only after the commit that stored its observation."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import pytest
import zenoh

from sct_model.events import ActionEvent, Event, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Receipt, Stream
from sensorimotor.store.replay import replay
from tests.waiting import CEILING_S, wait_until

AGENTS = 20
STEPS = 6


class SlowLog(SqlLog):
    """A log whose commits take a while (as on a server that flushes its WAL), and which
    fails every append from the ``fail_from``-th on (None: never)."""

    delay = 0.005
    fail_from: int | None = None
    appends = 0
    threads: set[str]

    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        self.appends += 1
        self.threads.add(threading.current_thread().name)
        if self.fail_from is not None and self.appends >= self.fail_from:
            raise OSError("disk full")
        time.sleep(self.delay)
        return super().append(events, expected=expected)


def _run(agent: str, seed: int) -> bytes:
    event = RunEvent(
        run="p", agent=agent, world="toy", n_actions=3, n_sensors=4, histories=(1, 2), seed=seed
    )
    return protocol.encode_event(event)


def _obs(agent: str, t: int) -> bytes:
    return protocol.encode_event(ObsEvent(run="p", agent=agent, t=t, s=(t * 7 + len(agent)) % 4))


def _fleet(db: str, log: SqlLog, pipeline: bool) -> Iterator[tuple[str, int, bool]]:
    """Step AGENTS agents STEPS steps each, every agent on its own: yields (agent, t, whether
    its observation and action were in the log when the action was published)."""
    seen: list[tuple[str, int, bool]] = []
    done = threading.Event()
    with (
        open_session(BusSettings()) as session,
        SqlLog.open(db) as reader,
        SMCService(session, log, service_id="p", pipeline=pipeline) as svc,
    ):

        def on_action(sample: zenoh.Sample) -> None:
            action = protocol.decode_event(sample.payload.to_bytes())
            assert isinstance(action, ActionEvent)
            kinds = {
                s.event.kind
                for s in reader.read(agent=action.agent)
                if getattr(s.event, "t", None) == action.t
            }
            seen.append((action.agent, action.t, {"obs", "action"} <= kinds))
            if action.t + 1 < STEPS:
                session.put(f"sct/{action.agent}/obs", _obs(action.agent, action.t + 1))
            elif sum(1 for _a, t, _ok in seen if t == STEPS - 1) == AGENTS:
                done.set()

        sub = session.declare_subscriber("sct/*/action", on_action)
        try:
            for i in range(AGENTS):
                session.put(f"sct/a{i}/run", _run(f"a{i}", i))
                session.put(f"sct/a{i}/obs", _obs(f"a{i}", 0))
            assert done.wait(CEILING_S), f"{len(seen)} actions of {AGENTS * STEPS}"
            assert svc.wait_idle(CEILING_S)
        finally:
            sub.undeclare()
    yield from seen


@pytest.mark.parametrize("pipeline", [True, False], ids=["pipelined", "in-worker"])
def test_each_action_is_published_after_its_commit(tmp_path: Path, pipeline: bool) -> None:
    db = str(tmp_path / "log.db")
    with SlowLog.open(db) as log:
        assert isinstance(log, SlowLog)
        log.threads = set()
        seen = list(_fleet(db, log, pipeline))
        # pipelined: the commits happen in the log thread (and fewer, larger ones than steps)
        assert ("sct-log" in log.threads) is pipeline
        assert log.appends < AGENTS * STEPS
    assert len(seen) == AGENTS * STEPS
    assert all(ok for _a, _t, ok in seen)
    result = replay(db, verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0


def test_pipelined_on_postgresql(pg_url: str) -> None:
    with SlowLog.open(pg_url) as log:
        assert isinstance(log, SlowLog)
        log.threads, log.delay = set(), 0.0
        seen = list(_fleet(pg_url, log, pipeline=None))  # type: ignore[arg-type]
        assert "sct-log" in log.threads  # PostgreSQL pipelines by default
    assert len(seen) == AGENTS * STEPS and all(ok for _a, _t, ok in seen)
    result = replay(pg_url, verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0


def test_a_failed_commit_in_the_log_thread_stops_the_service(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    published: list[tuple[str, int]] = []
    with open_session(BusSettings()) as session, SlowLog.open(db) as log:
        assert isinstance(log, SlowLog)
        log.threads, log.fail_from = set(), 2  # the runs go in; then the disk is full

        def on_action(sample: zenoh.Sample) -> None:
            action = protocol.decode_event(sample.payload.to_bytes())
            published.append((action.agent, getattr(action, "t", -1)))

        sub = session.declare_subscriber("sct/*/action", on_action)
        try:
            with SMCService(session, log, service_id="f", pipeline=True) as svc:
                for i in range(AGENTS):
                    session.put(f"sct/a{i}/run", _run(f"a{i}", i))
                assert svc.wait_idle(CEILING_S)
                for i in range(AGENTS):
                    session.put(f"sct/a{i}/obs", _obs(f"a{i}", 0))
                assert svc.wait_idle(CEILING_S)
                wait_until(lambda: svc.failed is not None, "the service stops on the failure")
                assert "disk full" in str(svc.failed)
                session.put("sct/a0/obs", _obs("a0", 0))  # after the failure: not answered
                assert svc.wait_idle(CEILING_S)
        finally:
            sub.undeclare()
    time.sleep(0.1)  # a wrong answer would have arrived (nothing to wait for when none does)
    assert published == []  # nothing that was not stored was answered
    with SqlLog.open(db) as reader:
        assert {s.event.kind for s in reader.read()} == {"run"}
