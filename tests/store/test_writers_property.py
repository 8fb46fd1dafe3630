"""Property (issue 24): two or three writers at once, each with its own connection (threads,
or processes), append random valid, stale and conflicting events to the same streams
through the write discipline: ``CheckedLog`` (the fold's check after the streams as read,
the positions expected checked under the write lock), or a writer with a fold of its own and
a ``FoldWriter``, as the service is (its fold takes the events first; a conflict puts the
streams back as the log has them, and the other writers' rows are folded).  Whatever the
interleaving, the log folds strictly, every event of an accepted append is in it exactly
once, no event of a refused append is, and it holds exactly the events the accepted appends
stored."""

from __future__ import annotations

import multiprocessing
import threading
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObsEvent,
    RunEvent,
    event_from_dict,
    event_to_dict,
)
from sct_model.fold import FoldError, Position
from sensorimotor.store.checked import CheckedLog, same_event
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.errors import ConcurrencyConflict, LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay

KINDS = ("next", "next", "next", "next", "stale", "obs0", "action", "end")
Op = tuple[int, str, int]
"""(stream, what to write, a value for s or a)."""

STYLES = ("checked", "fold")
Plan = list[tuple[str, list[Op]]]
"""Each writer: its style and what it writes."""

plans = st.lists(
    st.tuples(
        st.sampled_from(STYLES),
        st.lists(
            st.tuples(st.integers(0, 1), st.sampled_from(KINDS), st.integers(0, 5)),
            min_size=2,
            max_size=12,
        ),
    ),
    min_size=2,
    max_size=3,
)


def batch_for(pos: Position | None, stream: tuple[str, str], kind: str, value: int) -> list[Event]:
    """What this writer would write next on ``stream``, at ``pos`` as it last saw it."""
    run, agent = stream
    ids = {"run": run, "agent": agent}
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
        self.refused_events: list[Event] = []
        self.stored = 0
        self.refused = 0
        self.errors: list[str] = []
        self.lock = threading.Lock()

    def add(self, other: dict[str, Any]) -> None:
        with self.lock:
            self.accepted += [event_from_dict(d) for d in other["accepted"]]
            self.refused_events += [event_from_dict(d) for d in other["refused"]]
            self.stored += int(other["stored"])
            self.refused += len(other["refused"])
            self.errors += list(other["errors"])


def write_one(
    db: str, streams: list[tuple[str, str]], style: str, ops: list[Op], go: Any
) -> dict[str, Any]:
    """One writer's whole plan (in a thread or a process); what it stored and refused, as
    JSON-ready values.  ``go``: a barrier all writers wait at before their first append."""
    accepted: list[Event] = []
    refused: list[Event] = []
    stored = 0
    errors: list[str] = []
    try:
        with SqlLog.open(db) as sql:
            checked = CheckedLog(sql)
            result = replay(sql, progress=False, use_snapshots=False)
            fold, writer = result.fold, FoldWriter(sql, seen=result.last_seq)
            go.wait()
            for index, kind, value in ops:
                stream = streams[index]
                if style == "checked":
                    batch = batch_for(checked.position(stream), stream, kind, value)
                    try:
                        stored += checked.append(batch).stored
                    except LogError:  # refused by the fold, or the streams kept moving
                        refused += batch
                        continue
                    accepted += batch
                    continue
                for other in writer.others(look=True):  # what the others stored so far
                    try:
                        fold.apply(other.event)
                    except FoldError as exc:  # the log holds what no fold takes
                        errors.append(f"seq {other.seq} does not fold: {exc}")
                pos = fold.agents.get(stream)
                batch = batch_for(pos, stream, kind, value)
                probe = fold.copy()
                try:  # the writer's own fold takes the batch first, or it is refused
                    fresh = [e for e in batch if probe.apply(e)]
                except FoldError:
                    refused += batch
                    continue
                if not fresh:
                    accepted += batch  # the fold has it all: nothing to store
                    continue
                fold.apply_all(fresh)
                try:
                    stored += writer.append(fresh).stored
                except ConcurrencyConflict as conflict:
                    writer.reload(fold, conflict.conflicts)
                    refused += fresh
                    continue
                accepted += batch
    except BaseException as exc:
        errors.append(f"{type(exc).__name__}: {exc}")
    return {
        "accepted": [event_to_dict(e) for e in accepted],
        "refused": [event_to_dict(e) for e in refused],
        "stored": stored,
        "errors": errors,
    }


def run_threads(db: str, streams: list[tuple[str, str]], plan: Plan, out: Outcome) -> None:
    go = threading.Barrier(len(plan))
    threads = [
        threading.Thread(target=lambda s=s, o=o: out.add(write_one(db, streams, s, o, go)))
        for s, o in plan
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()


def check(
    db: str, plan: Plan, run: Callable[[str, list[tuple[str, str]], Plan, Outcome], None]
) -> None:
    tag = uuid.uuid4().hex[:8]
    streams = [(f"{tag}-r0", "a"), (f"{tag}-r1", "b")]
    out = Outcome()
    run(db, streams, plan, out)
    assert out.errors == []
    with SqlLog.open(db) as log:
        replay(log, strict=True, use_snapshots=False, progress=False)  # the log folds
        mine = [s.event for s in log.read() if (s.event.run, s.event.agent) in streams]
    assert len(mine) == out.stored  # each event stored by exactly one accepted append
    for event in out.accepted:  # and every accepted event is there
        assert any(same_event(stored, event) for stored in mine), event
    accepted = {repr(e) for e in out.accepted}
    for event in out.refused_events:  # a refused event is there only as another's
        if repr(event) not in accepted and not isinstance(event, RunEvent | EndEvent):
            assert not any(stored == event for stored in mine), event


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
def test_concurrent_writers_on_sqlite(sqlite_dir: Callable[[], str], plan: Plan) -> None:
    check(sqlite_dir(), plan, run_threads)


@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(plan=plans)
def test_concurrent_writers_on_postgresql(pg_url: str, plan: Plan) -> None:
    check(pg_url, plan, run_threads)


@pytest.fixture(scope="module")
def processes() -> Iterator[tuple[ProcessPoolExecutor, Any]]:
    """Three writer processes (spawned: no state of this one) and a manager for barriers."""
    context = multiprocessing.get_context("spawn")
    with context.Manager() as manager, ProcessPoolExecutor(3, mp_context=context) as pool:
        yield pool, manager


def in_processes(
    processes: tuple[ProcessPoolExecutor, Any],
) -> Callable[[str, list[tuple[str, str]], Plan, Outcome], None]:
    pool, manager = processes

    def run(db: str, streams: list[tuple[str, str]], plan: Plan, out: Outcome) -> None:
        go = manager.Barrier(len(plan))
        futures = [pool.submit(write_one, db, streams, s, o, go) for s, o in plan]
        for future in futures:
            out.add(future.result(timeout=120))

    return run


@settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(plan=plans)
def test_concurrent_writer_processes_on_sqlite(
    sqlite_dir: Callable[[], str], processes: tuple[ProcessPoolExecutor, Any], plan: Plan
) -> None:
    check(sqlite_dir(), plan, in_processes(processes))


@settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(plan=plans)
def test_concurrent_writer_processes_on_postgresql(
    pg_url: str, processes: tuple[ProcessPoolExecutor, Any], plan: Plan
) -> None:
    check(pg_url, plan, in_processes(processes))
