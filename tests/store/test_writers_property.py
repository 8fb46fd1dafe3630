"""Property (issue 24): two or three writers at once, each with its own connection, append
random valid, stale and conflicting events to the same streams through the write discipline
(``CheckedLog``: the fold's check after the streams as read, the positions expected checked
under the write lock).  Whatever the interleaving, the log folds strictly, every event of an
accepted append is in it, and it holds exactly the events the accepted appends stored."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import ActionEvent, EndEvent, Event, ObsEvent, RunEvent
from sensorimotor.store.checked import CheckedLog, same_event
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay

KINDS = ("next", "next", "next", "next", "stale", "obs0", "action", "end")
Op = tuple[int, str, int]
"""(stream, what to write, a value for s or a)."""

plans = st.lists(
    st.lists(
        st.tuples(st.integers(0, 1), st.sampled_from(KINDS), st.integers(0, 5)),
        min_size=2,
        max_size=12,
    ),
    min_size=2,
    max_size=3,
)


def batch_for(log: CheckedLog, stream: tuple[str, str], kind: str, value: int) -> list[Event]:
    """What this writer would write next on ``stream``, as it last read it."""
    run, agent = stream
    ids = {"run": run, "agent": agent}
    pos = log.position(stream)
    if pos is None:
        return [RunEvent(**ids, world="w", n_actions=3, n_sensors=4, histories=(1,), seed=1)]
    s, a = value % 4, value % 3
    if kind == "end":
        return [EndEvent(**ids)]
    if kind == "obs0" or pos.t < 0:
        return [ObsEvent(**ids, t=0, s=s)]
    if kind == "stale":  # an observation this writer has seen taken already, or another
        return [ObsEvent(**ids, t=pos.t, s=s)]
    if kind == "action":
        return [ActionEvent(**ids, t=pos.t, a=a, mode="explore")]
    out: list[Event] = []
    if pos.last_action is None or pos.last_action[0] != pos.t:
        out.append(ActionEvent(**ids, t=pos.t, a=a, mode="explore"))
    out.append(ObsEvent(**ids, t=pos.t + 1, s=s))
    return out


class Outcome:
    def __init__(self) -> None:
        self.accepted: list[Event] = []
        self.stored = 0
        self.refused = 0
        self.errors: list[BaseException] = []
        self.lock = threading.Lock()


def write(
    db: str, streams: list[tuple[str, str]], ops: list[Op], go: threading.Barrier, out: Outcome
) -> None:
    try:
        with SqlLog.open(db) as sql:
            log = CheckedLog(sql)
            go.wait()
            for index, kind, value in ops:
                batch = batch_for(log, streams[index], kind, value)
                try:
                    receipt = log.append(batch)
                except LogError:  # refused by the fold, or the streams kept moving
                    with out.lock:
                        out.refused += 1
                    continue
                with out.lock:
                    out.accepted += batch
                    out.stored += receipt.stored
    except BaseException as exc:
        out.errors.append(exc)


def check(db: str, plan: list[list[Op]]) -> None:
    tag = uuid.uuid4().hex[:8]
    streams = [(f"{tag}-r0", "a"), (f"{tag}-r1", "b")]
    out = Outcome()
    go = threading.Barrier(len(plan))
    threads = [threading.Thread(target=write, args=(db, streams, ops, go, out)) for ops in plan]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert out.errors == []
    with SqlLog.open(db) as log:
        replay(log, strict=True, use_snapshots=False, progress=False)  # the log folds
        mine = [s.event for s in log.read() if (s.event.run, s.event.agent) in streams]
    assert len(mine) == out.stored  # each event stored by exactly one accepted append
    for event in out.accepted:  # and every accepted event is there
        assert any(same_event(stored, event) for stored in mine), event


@pytest.fixture
def sqlite_dir(tmp_path: Path) -> Callable[[], str]:
    def fresh() -> str:
        return str(tmp_path / f"{uuid.uuid4().hex[:8]}.db")

    return fresh


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(plan=plans)
def test_concurrent_writers_on_sqlite(sqlite_dir: Callable[[], str], plan: list[list[Op]]) -> None:
    check(sqlite_dir(), plan)


@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(plan=plans)
def test_concurrent_writers_on_postgresql(pg_url: str, plan: list[list[Op]]) -> None:
    check(pg_url, plan)
