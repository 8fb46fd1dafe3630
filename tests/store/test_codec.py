"""Rows and events: encode/decode round trips, the episode count, and the fast column read."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import (
    STEP_KINDS,
    ActionEvent,
    EndEvent,
    Event,
    Kind,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sct_model.fold import Gate
from sensorimotor.store.codec import OBS, RUN, EpisodeCounter, decode, encode
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.scan import scan_log
from sensorimotor.store.schema import KIND_CODES, STEP_KINDS_MAX
from tests.synthetic import walk_events

ids = st.sampled_from(["r1", "r2", "run-x"])
agents = st.sampled_from(["a1", "bot_2"])
labels = st.one_of(st.none(), st.sampled_from(["cup", "ball", "böx", "a" * 200]))
small = st.integers(0, 6)
raws = st.one_of(
    st.none(),
    st.lists(
        st.one_of(st.none(), st.floats(allow_nan=False, allow_infinity=False, width=64)),
        max_size=4,
    ).map(tuple),
)


def events_strategy() -> st.SearchStrategy[Event]:
    return st.one_of(
        st.builds(
            RunEvent,
            run=ids,
            agent=agents,
            world=st.sampled_from(["arena", "pusher"]),
            n_actions=st.integers(1, 9),
            n_sensors=st.integers(1, 9),
            histories=st.lists(st.integers(1, 6), min_size=1, max_size=4, unique=True).map(tuple),
            seed=st.integers(0, 2**40),
            config=st.dictionaries(
                st.text(max_size=5), st.one_of(st.integers(), st.text(max_size=5)), max_size=3
            ),
        ),
        st.builds(ObsEvent, run=ids, agent=agents, t=small, s=small, object=labels, raw=raws),
        st.builds(
            ActionEvent,
            run=ids,
            agent=agents,
            t=small,
            a=small,
            mode=st.sampled_from(["explore", "reward", "penalty"]),
        ),
        st.builds(RewardEvent, run=ids, agent=agents, t=small, value=st.sampled_from([1, -1])),
        st.builds(ObjectEvent, run=ids, agent=agents, t=small, label=labels),
        st.builds(
            PhaseEvent,
            run=ids,
            agent=agents,
            t=small,
            phase=st.sampled_from(["learn", "exploit"]),
            strategy=st.one_of(st.none(), st.just("schema")),
        ),
        st.builds(EndEvent, run=ids, agent=agents),
    )


@given(events_strategy())
def test_encode_decode_round_trip(event: Event) -> None:
    parts = encode(event)
    back = decode(
        seq=1,
        kind=parts.kind,
        v=parts.v,
        t=parts.t,
        x=parts.x,
        label=parts.label,
        payload=parts.payload,
        run=event.run,
        agent=event.agent,
    )
    assert back == event
    assert parts.kind == KIND_CODES[event.kind]
    assert (parts.dig == 0) == (parts.payload is None)


def test_episode_counter() -> None:
    c = EpisodeCounter()
    first, other = (2, None, 0), (3, None, 0)  # the stored columns of two obs(0)
    assert c.place(RUN, 0) == 0
    assert c.place(OBS, 0, first) == 1
    assert c.place(OBS, 0, first) == 1  # a retry before the episode moved on
    assert c.place(KIND_CODES["action"], 0) == 1
    assert c.place(OBS, 0, other) == 2  # another obs(0): a new episode, as the fold has it
    assert c.place(OBS, 0, first) == 3  # and the first one again is one more
    assert c.place(OBS, 1) == 3
    assert c.place(OBS, 0, other) == 4  # after obs t>=1: a new episode
    assert c.place(RUN, 0) == 0  # a run event numbers afresh
    assert c.place(OBS, 0, first) == 1


def test_the_store_numbers_kinds_as_the_model_does() -> None:
    assert {name: int(code) for name, code in KIND_CODES.items()} == {
        "obs": 1,
        "action": 2,
        "reward": 3,
        "run": 4,
        "object": 5,
        "phase": 6,
        "end": 7,
    }  # the numbers every stored row carries: they never change
    assert all(KIND_CODES[kind.label] == kind == Kind.named(kind.label) for kind in Kind)
    assert STEP_KINDS == (Kind.OBS, Kind.ACTION, Kind.REWARD) and STEP_KINDS_MAX == Kind.REWARD
    assert all(encode(e).kind == Kind.named(e.kind) for e in walk_events(30))


def test_the_store_counts_episodes_as_the_fold_does() -> None:
    """The episode of every event the fold takes, as the store counts it from the stored
    columns (one rule, :func:`sct_model.fold.next_episode`), is the fold's own, retries of
    an obs(0) and repeated openings included."""
    run = RunEvent(run="r", agent="a", world="w", n_actions=2, n_sensors=3, histories=(1,), seed=0)
    obs = [ObsEvent(run="r", agent="a", t=0, s=s) for s in (0, 1)]
    events: list[Event] = [run]
    for s0 in (0, 0, 1, 0, 1, 1):  # an obs(0) again: a retry, or a new episode once moved on
        events += [obs[s0], obs[s0]]
        events += [
            ActionEvent(run="r", agent="a", t=0, a=1),
            ObsEvent(run="r", agent="a", t=1, s=2),
        ]
    gate, counter = Gate(), EpisodeCounter()
    for event in events:
        if not gate.admit(event):
            continue
        parts = encode(event)
        place = counter.place(parts.kind, parts.t, (parts.x, parts.label, parts.dig))
        assert place == gate.positions[("r", "a")].episode
    assert counter.ep == 6


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(events_strategy(), min_size=1, max_size=25), st.integers(1, 4))
def test_sql_and_memory_recorders_agree(events: list[Event], cut: int) -> None:
    """The same appends (with retries and repeats) store the same events in both."""
    memory = InMemoryRecorder()
    with SqlLog.open("sqlite://") as sql:
        batches = [events[:cut], events[cut:], events[: cut + 1], events]
        for batch in batches:
            a, b = memory.append(batch), sql.append(batch)
            assert (a.stored, a.duplicates, a.last_seq) == (b.stored, b.duplicates, b.last_seq)
        assert [s.event for s in memory.read()] == [s.event for s in sql.read()]


def plain_rows(log: SqlLog) -> list[tuple[int, ...]]:
    """kind, stream, t, x, label of every row in seq order, read row by row through the
    driver: what the column reads must give."""
    with log.read_tx() as conn:
        return [
            tuple(int(v) for v in row)
            for row in conn.exec_driver_sql(
                "SELECT kind, stream, t, x, label FROM sct_events ORDER BY seq"
            )
        ]


def scans_agree(db: str) -> None:
    with SqlLog.open(db, create=False) as log:
        packed = scan_log(log)
        plain = scan_log(log, allow_packed=False)
        for since, upto in ((0, None), (7, 40), (3, 3)):
            part = scan_log(log, since=since, upto=upto, agent="b")
            full = scan_log(log, since=since, upto=upto, agent="b", allow_packed=False)
            assert np.array_equal(part.t, full.t) and part.events == full.events
        rows = plain_rows(log)
    assert packed.packed and not plain.packed
    for name in ("kind", "stream", "t", "x", "label", "decoded"):
        assert np.array_equal(getattr(packed, name), getattr(plain, name)), name
    assert packed.events == plain.events
    assert packed.last_seq == plain.last_seq
    columns = np.stack([packed.kind, packed.stream, packed.t, packed.x, packed.label], axis=1)
    assert columns.tolist() == [list(row) for row in rows]


def test_packed_and_plain_reads_agree(sql_db: str) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(list(walk_events(300, episode=40, label_obs=True, reward_share=0.5)))
        log.append(list(walk_events(200, run="r2", agent="b", objects=("x", "y", "z"))))
    scans_agree(sql_db)


def test_column_reads_span_many_windows(sql_db: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows read window by window (and, with a stream filter, windows with no row of the
    stream) are put together in seq order."""
    monkeypatch.setattr("sensorimotor.store.scan.CHUNK", 64)
    with SqlLog.open(sql_db) as log:
        for k in range(4):
            log.append(list(walk_events(60, run=f"r{k}", agent="b", episode=25, seed=k)))
        log.append(list(walk_events(100, run="r9", agent="c", episode=30)))
    scans_agree(sql_db)


@pytest.mark.parametrize(
    "odd",
    [
        ObsEvent(run="r2", agent="b", t=2**50, s=1),  # t beyond the packed width
        ObsEvent(run="r2", agent="b", t=5, s=70_000),  # x beyond 16 bits
    ],
    ids=["huge-t", "huge-s"],
)
def test_values_too_big_to_pack_fall_back_to_plain_columns(sql_db: str, odd: Event) -> None:
    with SqlLog.open(sql_db) as log:
        log.append(list(walk_events(50, run="r2", agent="b", end=False)))
        log.append([odd])
        scan = scan_log(log)
    assert not scan.packed
    assert int(scan.t[-1]) == odd.t and int(scan.x[-1]) == odd.s


def test_postgres_rows_in_another_order_are_put_in_seq_order() -> None:
    """The server hands a window's rows in its scan order, with their seq: numpy sorts them
    where that is not seq order (no database needed: the answer is given)."""
    from sensorimotor.store import scan as scan_module

    class Answer:
        def execute(self, sql: str) -> None:
            assert "ORDER BY" not in sql

        def fetchone(self) -> tuple[int, bytes, bytes]:
            def blob(values: list[int]) -> bytes:
                return np.array(values, dtype=">i8").tobytes()

            return 4, blob([7, 5, 6, 9]), blob([70, -50, 60, 2**40])

    out = scan_module._postgres_columns(Answer(), ["x"], "seq > 0")
    assert out.tolist() == [[-50], [60], [70], [2**40]]
