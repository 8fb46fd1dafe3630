"""Property: random mixes of valid and invalid events, through every writer (the service, the
recorder API, import), always leave a log that folds strictly, and its replay is the live
model (the service's fold) and the same by columns as event by event."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
from sct_model.fold import FoldError, Gate
from sensorimotor.services import protocol
from sensorimotor.services.service import SMCService
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import import_jsonl, write_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.test_service_edges import Session

N_ACTIONS, N_SENSORS = 3, 3
AGENTS = ("a", "b")
KINDS = (
    *("next", "next", "next", "obs0", "obs", "action", "reward", "object", "phase"),
    *("run", "other run", "end", "repeat"),
)
"""What to draw next: mostly the next observation, often something out of place."""


def run_event(agent: str, n_actions: int = N_ACTIONS) -> RunEvent:
    return RunEvent(
        run=f"r-{agent}",
        agent=agent,
        world="w",
        n_actions=n_actions,
        n_sensors=N_SENSORS,
        histories=(1, 2),
        seed=5,
    )


@st.composite
def events(draw: st.DrawFn) -> list[Event]:
    """Mostly what a world would send next, with out-of-order, repeated and bad events."""
    out: list[Event] = []
    t = {a: -1 for a in AGENTS}
    for _ in range(draw(st.integers(5, 60))):
        agent = draw(st.sampled_from(AGENTS))
        ids = {"run": f"r-{agent}", "agent": agent}
        kind = draw(st.sampled_from(KINDS))
        tt = draw(st.integers(0, 5))
        if kind == "next":  # the next observation (or the run first)
            if t[agent] < 0 and draw(st.booleans()):
                out.append(run_event(agent))
            t[agent] = t[agent] + 1 if draw(st.integers(0, 5)) else 0
            mask = draw(st.sampled_from((None, (True, False, True), (False, True, True))))
            s = draw(st.integers(0, N_SENSORS - 1))
            out.append(ObsEvent(**ids, t=t[agent], s=s, mask=mask))
            if draw(st.booleans()):
                a = draw(st.integers(0, N_ACTIONS - 1))
                out.append(ActionEvent(**ids, t=t[agent], a=a))
        elif kind == "obs0":
            out.append(ObsEvent(**ids, t=0, s=draw(st.integers(0, N_SENSORS + 1))))
        elif kind == "obs":
            out.append(ObsEvent(**ids, t=tt, s=draw(st.integers(0, N_SENSORS - 1))))
        elif kind == "action":
            ep = draw(st.sampled_from((None, 1, 2, 3)))
            out.append(ActionEvent(**ids, t=tt, a=draw(st.integers(0, N_ACTIONS)), episode=ep))
        elif kind == "reward":
            out.append(RewardEvent(**ids, t=tt, value=draw(st.sampled_from((1, -1)))))
        elif kind == "object":
            out.append(ObjectEvent(**ids, t=tt, label=draw(st.sampled_from(("can", "box")))))
        elif kind == "phase":
            name = draw(st.sampled_from(("schema", "random", "nonsense")))
            out.append(PhaseEvent(**ids, t=tt, strategy=name))
        elif kind == "run":
            out.append(run_event(agent))
        elif kind == "other run":
            out.append(run_event(agent, n_actions=N_ACTIONS + 1))
        elif kind == "end":
            out.append(EndEvent(**ids))
        elif out:
            out.append(out[draw(st.integers(0, len(out) - 1))])
    return out


def folds_strictly(log: SqlLog) -> None:
    """The log folds from its first event to its last; columns and events agree."""
    by_events = replay(log, strict=True, vectorized=False, use_snapshots=False)
    assert by_events.skipped == []
    by_columns = replay(log, strict=True, use_snapshots=False)
    assert by_columns.fold.summary() == by_events.fold.summary()


PROPERTY = settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@PROPERTY
@given(events())
def test_through_the_service(stream: list[Event]) -> None:
    with SqlLog.open("sqlite://") as log:
        svc = SMCService(Session(), log)  # type: ignore[arg-type]
        for event in stream:
            topic = protocol.KIND_TOPIC[event.kind]
            svc.handle(f"sct/{event.agent}/{topic}", protocol.encode_event(event))
        folds_strictly(log)
        # the live fold holds the runs that go on; the others left memory (services/gone.py)
        live = svc.fold.summary()["agents"]
        full = replay(log, strict=True, use_snapshots=False).fold.summary()["agents"]
        assert [a for a in full if a in live] == live
        for a in full:
            if a not in live:
                assert svc.host.gone.get(a["run"], a["agent"]) is not None, a
        assert svc.stats.rejected + svc.stats.logged + svc.stats.retries > 0


@PROPERTY
@given(events(), st.integers(1, 7))
def test_through_the_recorder_api(stream: list[Event], batch: int) -> None:
    with SqlLog.open("sqlite://") as sql:
        log = CheckedLog(sql)
        for i in range(0, len(stream), batch):
            before = sql.last_seq()
            try:
                log.append(stream[i : i + batch])
            except Refused:
                assert sql.last_seq() == before  # all or nothing
        folds_strictly(sql)


@PROPERTY
@given(events())
def test_through_import(tmp_path_factory: object, stream: list[Event]) -> None:
    folder: Path = tmp_path_factory.mktemp("import")  # type: ignore[attr-defined]
    path = folder / "in.jsonl"
    with path.open("w") as fh:
        write_jsonl(stream, fh)
    gate, valid = Gate(), []
    for event in stream:  # what the fold takes of it, in order: a file that imports
        try:
            if gate.admit(event):
                valid.append(event)
        except FoldError:
            pass
    good = folder / "valid.jsonl"
    with good.open("w") as fh:
        write_jsonl(valid, fh)
    with SqlLog.open(str(folder / "log.db")) as log:
        half = folder / "half.jsonl"
        with half.open("w") as fh:
            write_jsonl(valid[: len(valid) // 2], fh)
        import_jsonl(log, half)
        assert import_jsonl(log, good).stored == len(valid) - len(valid) // 2
        assert import_jsonl(log, good).stored == 0  # a no-op the second time
        before = log.last_seq()
        try:
            import_jsonl(log, path)  # the raw mix, into the log that has the valid events
        except LogError:
            assert log.last_seq() == before  # refused: nothing imported
        folds_strictly(log)
        assert log.last_seq() >= len(valid)
