"""PostgreSQL at its commit: a step's append (an observation and its action, or a burst of
many agents' steps) is one round trip to the server, counted on the wire by a proxy."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import replace
from urllib.parse import urlsplit, urlunsplit

import pytest

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.errors import ConcurrencyConflict
from sensorimotor.store.log import SqlLog
from tests.fleet.pgwire import CountingProxy
from tests.waiting import wait_until


@pytest.fixture
def counted(pg_url: str) -> Iterator[tuple[str, CountingProxy]]:
    """``pg_url`` through the counting proxy (no TLS, so that it can read the messages)."""
    parts = urlsplit(pg_url)
    with CountingProxy((parts.hostname or "127.0.0.1", parts.port or 5432)) as proxy:
        netloc = f"{parts.username}@127.0.0.1:{proxy.port}"
        query = f"{parts.query}&sslmode=disable&gssencmode=disable"
        yield urlunsplit((parts.scheme, netloc, parts.path, query, "")), proxy


def _run(agent: str) -> RunEvent:
    return RunEvent(
        run="r", agent=agent, world="toy", n_actions=3, n_sensors=4, histories=(1,), seed=1
    )


def _step(agent: str, t: int) -> list[ObsEvent | ActionEvent]:
    return [
        ObsEvent(run="r", agent=agent, t=t, s=t % 4),
        ActionEvent(run="r", agent=agent, t=t, a=1),
    ]


def test_a_step_is_one_round_trip(counted: tuple[str, CountingProxy]) -> None:
    url, proxy = counted
    with SqlLog.open(url) as log:
        writer = FoldWriter(log)
        writer.append([_run("a")])
        writer.append(_step("a", 0))  # the first look at the stream fills the caches
        for t in range(1, 6):
            before = proxy.waits()
            receipt = writer.append(_step("a", t))
            assert (receipt.stored, receipt.duplicates) == (2, 0)
            assert proxy.waits() - before == 1, proxy.kinds()
        assert [s.event for s in log.read()][-2:] == _step("a", 5)


def test_a_burst_of_many_agents_is_one_round_trip(counted: tuple[str, CountingProxy]) -> None:
    url, proxy = counted
    agents = [f"a{i}" for i in range(20)]
    with SqlLog.open(url) as log:
        writer = FoldWriter(log)
        writer.append([_run(a) for a in agents])
        writer.append([e for a in agents for e in _step(a, 0)])
        before = proxy.waits()
        burst = [e for t in (1, 2) for a in agents for e in _step(a, t)]
        receipt = writer.append(burst)
        assert proxy.waits() - before == 1, proxy.kinds()
        assert receipt.stored == len(burst)
        assert [s.event for s in log.read()][-len(burst) :] == burst
        assert receipt.positions == {("r", a): s.seq for s in log.read() for a in [s.event.agent]}


def test_the_one_round_trip_still_refuses_a_moved_stream(pg_url: str) -> None:
    """Another writer's row between two appends: the guarded INSERT stores nothing, and the
    append is refused as before (the write discipline), then goes on once folded."""
    with SqlLog.open(pg_url) as log, SqlLog.open(pg_url) as other:
        writer = FoldWriter(log)
        writer.append([_run("a"), _run("b")])
        writer.append([*_step("a", 0), *_step("b", 0)])
        writer.append(_step("a", 1))  # the fast path now knows every stream
        other.append(_step("b", 1))
        with pytest.raises(ConcurrencyConflict):
            writer.append([*_step("a", 2), *_step("b", 2)])
        assert [s.event for s in log.read()][-2:] == _step("b", 1)
        assert writer.append(_step("a", 2)).stored == 2  # a's stream did not move


def test_a_retried_step_is_a_duplicate(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        log.append([_run("a")])
        log.append(_step("a", 0))
        first = log.append(_step("a", 1))
        again = log.append(_step("a", 1))
        assert (again.stored, again.duplicates) == (0, 2)
        assert again.last_seq == first.last_seq
        assert log.append(_step("a", 2)).stored == 2
        assert [s.event.t for s in list(log.read())[1:]] == [0, 0, 1, 1, 2, 2]


def test_a_service_step_is_one_round_trip(counted: tuple[str, CountingProxy]) -> None:
    """The service's own path (admission, fold, decision, the write discipline's positions,
    the commit) adds nothing: one round trip per observation, on PostgreSQL's default
    (the log thread commits)."""
    url, proxy = counted
    with open_session(BusSettings()) as session, SqlLog.open(url) as log:
        got: list[int] = []
        sub = session.declare_subscriber(
            protocol.key("a", "action"),
            lambda sample: got.append(protocol.decode_event(sample.payload.to_bytes()).t),
        )
        with SMCService(session, log) as svc:
            svc.handle(protocol.key("a", "run"), protocol.encode_event(_run("a")))
            for t in range(2):  # the first steps fill the caches
                svc.handle(protocol.key("a", "obs"), protocol.encode_event(_step("a", t)[0]))
            before = proxy.waits()
            for t in range(2, 7):
                svc.handle(protocol.key("a", "obs"), protocol.encode_event(_step("a", t)[0]))
            assert proxy.waits() - before == 5, proxy.kinds()
        sub.undeclare()
        assert [s.event.kind for s in log.read()][-2:] == ["obs", "action"]
        wait_until(lambda: len(got) == 7, "the seven actions")


def test_a_failed_one_trip_append_stores_nothing_and_the_log_goes_on(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        writer = FoldWriter(log)
        writer.append([_run("a")])
        writer.append(_step("a", 0))
        good = log._sql
        broken = str(good.insert_columns_if_at).replace("bigint[]", "nope[]")
        log._sql = replace(good, insert_columns_if_at=broken)
        with pytest.raises(Exception, match="nope"):
            writer.append(_step("a", 1))
        log._sql = good
        assert [s.event.kind for s in log.read()] == ["run", "obs", "action"]
        assert writer.append(_step("a", 1)).stored == 2
        assert [s.event for s in log.read()][-2:] == _step("a", 1)


def test_values_bound_in_the_one_message_come_back_as_they_went(
    counted: tuple[str, CountingProxy],
) -> None:
    """The one-trip append binds its values in the client: quotes, backslashes, a semicolon
    and text beyond ASCII in a label, and a payload, are stored as they are."""
    url, proxy = counted
    label = "o'brien \\\"; DROP TABLE sct_events; -- ü"
    with SqlLog.open(url) as log:
        writer = FoldWriter(log)
        writer.append([_run("a")])
        steps = [
            [
                ObsEvent(run="r", agent="a", t=t, s=1, object=label, raw=(0.5, None), mask=None),
                ActionEvent(run="r", agent="a", t=t, a=2, mode="it's"),
            ]
            for t in range(3)
        ]
        for events in steps:  # the first through the general path (the labels are new)
            before = proxy.waits()
            assert writer.append(events).stored == 2
        assert proxy.waits() - before == 1  # the last one in one message
        assert [s.event for s in log.read()][1:] == [e for step in steps for e in step]


def test_a_step_goes_on_where_its_prepared_statement_was_dropped(
    counted: tuple[str, CountingProxy],
) -> None:
    """The one-trip INSERT is prepared on the connection by the first step that uses it;
    a DEALLOCATE ALL by someone else on that connection costs the next step a retry, not
    the step."""
    url, proxy = counted
    with SqlLog.open(url) as log:
        writer = FoldWriter(log)
        writer.append([_run("a")])
        for t in range(3):
            writer.append(_step("a", t))
        dbapi = log._dbapi()
        dbapi.execute("DEALLOCATE ALL")
        dbapi.commit()
        assert writer.append(_step("a", 3)).stored == 2
        before = proxy.waits()
        assert writer.append(_step("a", 4)).stored == 2
        assert proxy.waits() - before == 1, proxy.kinds()
        assert [s.event for s in log.read()][-4:] == _step("a", 3) + _step("a", 4)


def test_writers_preparing_at_once_do_not_deadlock(pg_url: str) -> None:
    """Several logs take their first one-trip step (which prepares the INSERT) at the same
    moment: the PREPARE comes after the table lock, so no writer holds the table's row lock
    while it waits for the table lock (the server found a deadlock when it came first)."""
    writers, rounds = 4, 6
    errors: list[BaseException] = []
    for r in range(rounds):
        ready = threading.Barrier(writers)

        def write(i: int, r: int = r, ready: threading.Barrier = ready) -> None:
            try:
                with SqlLog.open(pg_url) as log:
                    agent = f"r{r}w{i}"
                    log.append([_run(agent)])
                    log.append(_step(agent, 0))  # the caches: the next step is a one-trip one
                    ready.wait(timeout=60)
                    assert log.append(_step(agent, 1)).stored == 2
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=write, args=(i,)) for i in range(writers)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    assert errors == []
    with SqlLog.open(pg_url) as log:
        assert sum(1 for s in log.read() if s.event.kind == "action") == 2 * writers * rounds
