"""Edge cases of the service, driven through ``handle`` with a stub session (no zenoh):
restarts, retries across episodes, snapshots, failures and bad input."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import Event, ObsEvent, RewardEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.daemon import CHECKPOINT_PAGES
from sensorimotor.services.service import SMCService, StorageFailure
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder, Receipt, Stream
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import decode_snapshot, encode_snapshot

R = {"run": "r", "agent": "ag"}


class Publisher:
    def __init__(self, out: list[dict[str, Any]]) -> None:
        self.out = out

    def put(self, payload: bytes) -> None:
        self.out.append(protocol.decode(payload))

    def undeclare(self) -> None:
        pass


class Session:
    """Just enough of a zenoh session for the service's publishing."""

    def __init__(self) -> None:
        self.out: list[dict[str, Any]] = []

    def declare_publisher(self, *_args: object, **_kwargs: object) -> Publisher:
        return Publisher(self.out)


def send(svc: SMCService, topic: str, event: Event) -> None:
    svc.handle(f"sct/ag/{topic}", protocol.encode_event(event))


def start(svc: SMCService, **sizes: Any) -> None:
    fields: dict[str, Any] = {"n_actions": 8, "n_sensors": 2, "histories": (1,), "seed": 3}
    send(svc, "run", RunEvent(**R, world="w", **(fields | sizes)))


def kinds(rec: InMemoryRecorder) -> list[tuple[str, int | None]]:
    return [(s.event.kind, getattr(s.event, "t", None)) for s in rec.read()]


def test_a_retried_first_observation_after_a_restart_is_a_retry() -> None:
    rec, session = InMemoryRecorder(), Session()
    svc = SMCService(session, rec)  # type: ignore[arg-type]
    start(svc)
    send(svc, "obs", ObsEvent(**R, t=0, s=0))  # its action is lost; the service restarts
    restarted = SMCService(session, rec, replay(rec).fold)  # type: ignore[arg-type]
    send(restarted, "obs", ObsEvent(**R, t=0, s=0))
    assert [(m["t"], m["a"]) for m in session.out] == [
        (session.out[0]["t"], session.out[0]["a"])
    ] * 2
    assert kinds(rec) == [("run", None), ("obs", 0), ("action", 0)]
    assert replay(rec).fold.state("r", "ag").model.episodes == 1


def test_a_reward_resent_after_a_new_episode_began_is_not_stored_there() -> None:
    rec, session = InMemoryRecorder(), Session()
    svc = SMCService(session, rec)  # type: ignore[arg-type]
    start(svc, n_actions=2)
    for t, s in enumerate((0, 1, 0)):
        send(svc, "obs", ObsEvent(**R, t=t, s=s))
    send(svc, "reward", RewardEvent(**R, t=1, value=1))
    send(svc, "obs", ObsEvent(**R, t=0, s=1))  # episode 2; its action is slow
    send(svc, "reward", RewardEvent(**R, t=1, value=1))  # the link's retry re-sends it
    send(svc, "obs", ObsEvent(**R, t=0, s=1))
    assert kinds(rec)[-3:] == [("reward", 1), ("obs", 0), ("action", 0)]
    assert svc.fold.state("r", "ag").pending == {}
    assert svc.stats.rejected == 1


def test_a_snapshot_covers_exactly_the_log_up_to_its_seq() -> None:
    rec, session = InMemoryRecorder(), Session()
    snaps: list[tuple[int, bytes]] = []
    svc = SMCService(  # type: ignore[arg-type]
        session,
        rec,
        snapshot_every=8,
        snapshot=lambda f, seq: snaps.append((seq, encode_snapshot(f))),
    )
    start(svc, n_actions=2)
    for t, s in enumerate((0, 1, 0)):
        send(svc, "obs", ObsEvent(**R, t=t, s=s))
    send(svc, "reward", RewardEvent(**R, t=1, value=1))  # the 8th event: a snapshot follows
    seq, blob = snaps[-1]
    resumed = decode_snapshot(blob)
    for stored in rec.read(seq):
        resumed.apply(stored.event)
    assert seq == rec.last_seq() == 8
    assert resumed.summary() == replay(rec).fold.summary()
    assert resumed.state("r", "ag").rewards == 1


class Flaky(InMemoryRecorder):
    fail = False

    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        if self.fail:
            self.fail = False
            raise OSError("database is locked")
        return super().append(events, expected=expected)


def test_no_snapshot_after_the_log_failed() -> None:
    rec, session = Flaky(), Session()
    snaps: list[int] = []
    svc = SMCService(session, rec, snapshot=lambda f, seq: snaps.append(seq))  # type: ignore[arg-type]
    start(svc, n_actions=2)
    send(svc, "obs", ObsEvent(**R, t=0, s=0))
    rec.fail = True
    with pytest.raises(StorageFailure, match="database is locked"):
        send(svc, "obs", ObsEvent(**R, t=1, s=1))
    svc.failed = OSError("database is locked")  # what the worker records before it stops
    svc.take_snapshot()
    assert snaps == []


def test_an_observation_that_waited_gets_its_action_on_a_retry_after_a_restart() -> None:
    rec, session = InMemoryRecorder(), Session()
    svc = SMCService(session, rec)  # type: ignore[arg-type]
    start(svc, n_actions=2)
    send(svc, "obs", ObsEvent(**R, t=0, s=0))
    svc.handle("sct/ag/control", protocol.encode(protocol.Control("ag", "pause").to_message()))
    send(svc, "obs", ObsEvent(**R, t=1, s=1))  # logged; waits for a resume
    restarted = SMCService(session, rec, replay(rec).fold)  # type: ignore[arg-type]
    n = len(session.out)
    send(restarted, "obs", ObsEvent(**R, t=1, s=1))
    assert [m["t"] for m in session.out[n:]] == [1]
    assert replay(rec, verify=True).fold.verify_stats()["share"] == 1.0


def test_bad_run_sizes_and_control_values_are_rejected_not_logged() -> None:
    rec, session = InMemoryRecorder(), Session()
    svc = SMCService(session, rec)  # type: ignore[arg-type]
    start(svc, n_actions=2, histories=(100,))
    start(svc, n_actions=50, n_sensors=50, histories=(1, 2, 3, 4, 5, 6, 7, 8))
    assert svc.stats.rejected == 2 and list(rec.read()) == []
    start(svc, n_actions=2)
    long = {"kind": "control", "agent": "ag", "command": "phase", "value": "x" * 201}
    svc.handle("sct/ag/control", protocol.encode(long))
    assert svc.stats.rejected == 3
    assert kinds(rec) == [("run", None)]


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class Query:
    """A state query as zenoh hands it to the queryable."""

    def __init__(self, key: str, payload: bytes | None = None) -> None:
        self.key_expr = key
        self.payload = None if payload is None else Payload(payload)
        self.source_info = None
        self.replies: list[Any] = []

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.append(protocol.decode(payload))


def test_a_state_query_that_fails_is_counted_and_one_while_stopping_is_not_answered() -> None:
    svc = SMCService(Session(), InMemoryRecorder())  # type: ignore[arg-type]
    start(svc)
    good = Query("sct/ag/state")
    svc.desk.answer(good)  # type: ignore[arg-type]
    assert good.replies and good.replies[0]["agents"][0]["agent"] == "ag"
    for _ in range(3):  # a key the protocol does not know, asked again and again
        svc.desk.answer(Query("sct/**"))  # type: ignore[arg-type]
    assert svc.state()["rejected"]["bad-query"]["count"] == 3
    svc.closing = True  # stop() sets it first: the log may be closed under a late query
    late = Query("sct/ag/state")
    svc.desk.answer(late)  # type: ignore[arg-type]
    assert late.replies == []


def test_the_service_sets_its_checkpoint_interval(tmp_path: Path) -> None:
    """The service's connection lets the write-ahead log grow to CHECKPOINT_PAGES pages
    before a commit copies it into the file; the log reads the same."""
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.checkpoint_every(CHECKPOINT_PAGES)
        raw = log._dbapi()
        assert raw.execute("PRAGMA wal_autocheckpoint").fetchone() == (CHECKPOINT_PAGES,)
        log.append(
            [
                RunEvent(
                    run="r",
                    agent="a",
                    world="toy",
                    n_actions=3,
                    n_sensors=4,
                    histories=(1,),
                    seed=1,
                )
            ]
        )
        assert [s.event.kind for s in log.read()] == ["run"]
