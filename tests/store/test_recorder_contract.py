"""One contract, every recorder: in memory, SQLite file, SQLite in memory, PostgreSQL."""

from __future__ import annotations

import threading

import pytest

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Recorder
from tests.store.conftest import Backend


def run_event(run: str = "r1", agent: str = "a1", **config: object) -> RunEvent:
    return RunEvent(
        run=run,
        agent=agent,
        world="toy",
        n_actions=3,
        n_sensors=4,
        histories=(1, 2),
        seed=5,
        config=config,
    )


def episode(run: str = "r1", agent: str = "a1", steps: int = 3, s0: int = 1) -> list[Event]:
    """obs(0), then action(t), reward(t), obs(t+1) for t < steps."""
    out: list[Event] = [ObsEvent(run=run, agent=agent, t=0, s=s0)]
    for t in range(steps):
        out.append(ActionEvent(run=run, agent=agent, t=t, a=t % 3, mode="explore"))
        out.append(RewardEvent(run=run, agent=agent, t=t, value=1 if t % 2 else -1))
        out.append(ObsEvent(run=run, agent=agent, t=t + 1, s=(t + 2) % 4))
    return out


def every_kind(run: str = "r1", agent: str = "a1") -> list[Event]:
    return [
        run_event(run, agent, strategy="schema", nested={"x": [1, 2.5, None]}),
        PhaseEvent(run=run, agent=agent, t=0, phase="explore", strategy="schema"),
        ObjectEvent(run=run, agent=agent, t=0, label="cup"),
        ObsEvent(run=run, agent=agent, t=0, s=2, object="cup", raw=(0.25, None, 3.0)),
        ActionEvent(run=run, agent=agent, t=0, a=1, mode="reward"),
        RewardEvent(run=run, agent=agent, t=0, value=-1),
        ObsEvent(run=run, agent=agent, t=1, s=3),
        ObjectEvent(run=run, agent=agent, t=1, label=None),
        PhaseEvent(run=run, agent=agent, t=1, phase="exploit"),
        EndEvent(run=run, agent=agent),
    ]


def events_of(rec: Recorder, since: int = 0, upto: int | None = None) -> list[Event]:
    return [s.event for s in rec.read(since, upto)]


class TestRecorderContract:
    def test_empty_log(self, backend: Backend) -> None:
        rec = backend.recorder()
        assert rec.last_seq() == 0
        assert list(rec.read()) == []
        assert rec.append([]).stored == 0

    def test_every_kind_reads_back_equal_and_in_order(self, backend: Backend) -> None:
        rec = backend.recorder()
        events = every_kind()
        receipt = rec.append(events)
        assert (receipt.stored, receipt.duplicates) == (len(events), 0)
        stored = list(rec.read())
        assert [s.event for s in stored] == events
        seqs = [s.seq for s in stored]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert rec.last_seq() == receipt.last_seq == seqs[-1]

    def test_read_since_and_upto(self, backend: Backend) -> None:
        rec = backend.recorder()
        rec.append([run_event(), *episode(steps=4)])
        everything = list(rec.read())
        middle = everything[4].seq
        assert [s.seq for s in rec.read(middle)] == [s.seq for s in everything[5:]]
        assert [s.seq for s in rec.read(0, middle)] == [s.seq for s in everything[:5]]
        assert list(rec.read(everything[-1].seq)) == []

    def test_seq_order_across_batches_and_streams(self, backend: Backend) -> None:
        rec = backend.recorder()
        a = [run_event("r1", "a1"), *episode("r1", "a1")]
        b = [run_event("r2", "b1"), *episode("r2", "b1", s0=2)]
        rec.append(a[:3])
        rec.append(b[:5])
        rec.append(a[3:])
        rec.append(b[5:])
        assert events_of(rec) == a[:3] + b[:5] + a[3:] + b[5:]

    def test_read_one_run_or_agent(self, backend: Backend) -> None:
        rec = backend.recorder()
        a = [run_event("r1", "a1"), *episode("r1", "a1")]
        b = [run_event("r1", "a2"), *episode("r1", "a2")]
        c = [run_event("r2", "a1"), *episode("r2", "a1")]
        rec.append(a + b + c)
        assert [s.event for s in rec.read(run="r1", agent="a2")] == b
        assert [s.event for s in rec.read(run="r2")] == c
        assert [s.event for s in rec.read(agent="a1")] == a + c
        assert list(rec.read(run="nope")) == []

    def test_retried_publish_is_stored_once(self, backend: Backend) -> None:
        rec = backend.recorder()
        events = [run_event(), *episode(steps=2)]
        rec.append(events)
        retry = rec.append([events[-1]])
        assert (retry.stored, retry.duplicates) == (0, 1)
        again = rec.append(events)  # a whole batch resent (its ack was lost)
        assert (again.stored, again.duplicates) == (0, len(events))
        assert events_of(rec) == events

    def test_step_by_step_appends_with_retries(self, backend: Backend) -> None:
        # the service's hot path: an observation and its action per append (on SQLite one
        # multi-row INSERT once the stream is known), some observations retried
        rec = backend.recorder()
        first = [run_event(), ObsEvent(run="r1", agent="a1", t=0, s=1)]
        rec.append(first)
        stored = list(first)

        def newest() -> int:  # seq of the newest stored event (PostgreSQL's seqs have gaps)
            return [s.seq for s in rec.read()][-1]

        for t in range(6):
            obs = ObsEvent(run="r1", agent="a1", t=t, s=(t + 1) % 4)
            act = ActionEvent(run="r1", agent="a1", t=t, a=t % 3, mode="explore")
            batch = [act] if t == 0 else [obs, act]
            receipt = rec.append(batch)
            assert (receipt.stored, receipt.duplicates) == (len(batch), 0)
            stored += batch
            assert receipt.last_seq == rec.last_seq() == newest()
            again = rec.append(batch[-1:] if t % 2 else batch)  # a retry: nothing new
            assert again.stored == 0 and again.last_seq == receipt.last_seq
            reward = RewardEvent(run="r1", agent="a1", t=t, value=1)
            mixed = rec.append([batch[-1], reward])
            assert (mixed.stored, mixed.duplicates) == (1, 1)
            stored.append(reward)
            assert mixed.last_seq == rec.last_seq() == newest() > receipt.last_seq
        assert events_of(rec) == stored

    def test_duplicates_inside_one_batch(self, backend: Backend) -> None:
        rec = backend.recorder()
        obs = ObsEvent(run="r1", agent="a1", t=0, s=1)
        receipt = rec.append([run_event(), obs, obs])
        assert (receipt.stored, receipt.duplicates) == (2, 1)

    def test_retried_first_observation_is_not_a_new_episode(self, backend: Backend) -> None:
        rec = backend.recorder()
        obs0 = ObsEvent(run="r1", agent="a1", t=0, s=1)
        act0 = ActionEvent(run="r1", agent="a1", t=0, a=2)
        rec.append([run_event(), obs0, act0])
        assert rec.append([obs0]).stored == 0  # the action got lost: obs(0) is sent again
        assert rec.append([act0]).stored == 0

    def test_identical_new_episode_is_stored(self, backend: Backend) -> None:
        rec = backend.recorder()
        first = episode(steps=2)
        rec.append([run_event(), *first])
        second = rec.append(first)  # the same steps again, after obs t>=1: a new episode
        assert (second.stored, second.duplicates) == (len(first), 0)
        assert events_of(rec)[1:] == first + first

    def test_reimport_of_a_run_and_of_a_longer_one(self, backend: Backend) -> None:
        rec = backend.recorder()
        run = [run_event(), *episode(steps=2), *episode(steps=2), *episode(steps=3)]
        rec.append(run[:9])
        longer = rec.append(run)  # from its run event: numbered as when first stored
        assert (longer.stored, longer.duplicates) == (len(run) - 9, 9)
        assert events_of(rec) == run
        assert rec.append(run).stored == 0
        more = rec.append(episode(steps=1))  # and the live stream goes on after the retry
        assert more.stored == 4

    def test_values_that_differ_are_not_duplicates(self, backend: Backend) -> None:
        rec = backend.recorder()
        base = [run_event(), ObsEvent(run="r1", agent="a1", t=0, s=1)]
        rec.append(base)
        variants: list[Event] = [
            ActionEvent(run="r1", agent="a1", t=0, a=1, mode="explore"),
            ActionEvent(run="r1", agent="a1", t=0, a=1, mode="reward"),
            RewardEvent(run="r1", agent="a1", t=0, value=1),
            RewardEvent(run="r1", agent="a1", t=0, value=-1),
            PhaseEvent(run="r1", agent="a1", t=0, phase="learn"),
            PhaseEvent(run="r1", agent="a1", t=0, strategy="schema"),
        ]
        assert rec.append(variants).stored == len(variants)

    def test_a_failing_batch_stores_nothing(self, backend: Backend) -> None:
        rec = backend.recorder()
        rec.append([run_event()])
        bad = [
            ObsEvent(run="r9", agent="new", t=0, s=1, object="brand-new-label"),
            run_event("r9", "other", bad=object()),  # not JSON: fails mid-batch
            ObsEvent(run="r1", agent="a1", t=0, s=1),
        ]
        with pytest.raises(LogError, match="JSON"):
            rec.append(bad)
        assert len(events_of(rec)) == 1
        good = [
            run_event("r9", "new"),
            ObsEvent(run="r9", agent="new", t=0, s=1, object="brand-new-label"),
        ]
        assert rec.append(good).stored == 2  # nothing of the failed batch is cached either
        assert events_of(rec)[1:] == good

    def test_two_writers_on_one_log(self, backend: Backend) -> None:
        if not backend.shared:
            pytest.skip(f"{backend.name}: one recorder per log")
        errors: list[BaseException] = []

        def write(run: str) -> None:
            try:
                rec = backend.open()
                try:
                    rec.append([run_event(run, "a")])
                    for _ in range(20):
                        rec.append(episode(run, "a", steps=2))
                finally:
                    rec.close()
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=write, args=(f"w{i}",)) for i in range(2)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        assert errors == []
        rec = backend.recorder()
        stored = list(rec.read())
        assert len(stored) == 2 * (1 + 20 * 7)
        for run in ("w0", "w1"):
            mine = [s.event for s in stored if s.event.run == run]
            assert mine == [run_event(run, "a")] + episode(run, "a", steps=2) * 20


class TestSqlAtomicity:
    """A batch that the database itself rejects half-way leaves nothing behind."""

    def test_database_error_mid_batch(self, sql_db: str) -> None:
        with SqlLog.open(sql_db) as log:
            log.append([run_event()])
            with log.write_tx() as conn:
                if log.dialect == "sqlite":
                    conn.exec_driver_sql(
                        "CREATE TRIGGER boom BEFORE INSERT ON sct_events WHEN NEW.t = 13 "
                        "BEGIN SELECT RAISE(ABORT, 'boom'); END"
                    )
                else:
                    conn.exec_driver_sql(
                        "CREATE FUNCTION boom() RETURNS trigger LANGUAGE plpgsql AS $$ "
                        "BEGIN IF NEW.t = 13 THEN RAISE EXCEPTION 'boom'; END IF; "
                        "RETURN NEW; END $$"
                    )
                    conn.exec_driver_sql(
                        "CREATE TRIGGER boom BEFORE INSERT ON sct_events "
                        "FOR EACH ROW EXECUTE FUNCTION boom()"
                    )
            steps = [ObsEvent(run="r1", agent="a1", t=t, s=1) for t in range(20)]
            with pytest.raises(Exception, match="boom"):
                log.append(steps)
            assert log.last_seq() == 1
            assert [s.event for s in log.read()] == [run_event()]
            assert log.append(steps[:10]).stored == 10  # the log is usable afterwards
