"""The SMC service with in-process zenoh: a scripted adapter drives a learn-and-exploit run."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from sct_model import Fold
from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.link import AgentLink, LinkError
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until


@pytest.fixture
def service(session: zenoh.Session) -> Iterator[SMCService]:
    with SMCService(session, InMemoryRecorder(), service_id="test") as svc:
        yield svc


def settle(service: SMCService, received: int) -> None:
    """Wait until the service has received ``received`` messages and handled them all
    (same-session delivery still goes through zenoh's callback threads)."""
    wait_until(
        lambda: service.stats.received >= received,
        lambda: f"{received} messages received (got {service.stats.received})",
        every=0.002,
    )
    assert service.wait_idle(CEILING_S)


def replayed(recorder: InMemoryRecorder, verify: bool = True) -> Fold:
    fold = Fold(verify=verify)
    for stored in recorder.read():
        fold.apply(stored.event)
    return fold


def query_state(session: zenoh.Session, agent: str) -> dict[str, object]:
    replies = list(session.get(protocol.key(agent, "state"), timeout=CEILING_S))
    assert replies, "the service answers the state query"
    return protocol.decode(replies[0].ok.payload.to_bytes())


def test_learn_then_exploit_over_the_bus(session: zenoh.Session, service: SMCService) -> None:
    switch = protocol.encode(protocol.Control("toy1", "strategy", "hierarchical").to_message())

    def exploit_after_learning(t: int, _info: dict[str, object]) -> None:
        if t == 400:  # learned: switch to the hierarchical strategy of III-A-3
            session.put(protocol.key("toy1", "control"), switch)

    with AgentLink(session, "toy1") as link:
        report = run_world(
            ToyWorld(),
            link,
            steps=600,
            seed=4,
            run="r-learn",
            histories=(1, 2),
            on_step=exploit_after_learning,
        )
    assert service.wait_idle(CEILING_S)
    assert report.steps == 600 and report.rewards > 0
    assert service.stats.actions == 601  # one per observation, the last one included
    fold = replayed(service.recorder)  # type: ignore[arg-type]
    assert fold.verify_stats()["share"] == 1.0 and fold.verify_stats()["decisions"] == 601
    st = fold.state("r-learn", "toy1")
    assert st.strategy.name == "hierarchical" and st.ended
    assert st.rewards == report.rewards
    assert ("r-learn", "toy1") not in service.fold.agents  # it ended: it left memory
    asked = service.state("toy1", run="r-learn")["agents"]  # folded from the log again
    mine = [{k: v for k, v in a.items() if k not in ("paused", "running", "owner")} for a in asked]
    assert mine == [fold.summary_of("r-learn", "toy1")]
    # exploitation pays: after the switch, in reading 3 the agent takes the rewarded action
    events = [s.event for s in service.recorder.read()]
    seen = {e.t: e.s for e in events if isinstance(e, ObsEvent)}
    chosen = [e.a for e in events if e.kind == "action" and e.t > 420 and seen[e.t] == 3]
    assert len(chosen) > 20
    assert chosen.count(2) / len(chosen) > 0.9


def test_state_queryable(session: zenoh.Session, service: SMCService) -> None:
    with AgentLink(session, "q") as link:
        link.wait_for_service(CEILING_S)
        link.start(
            RunEvent(
                run="r", agent="q", world="toy", n_actions=4, n_sensors=5, histories=(1, 2), seed=1
            )
        )
        for t in range(5):
            link.observe(ObsEvent(run="r", agent="q", t=t, s=t % 5))
        state = query_state(session, "q")
    agents = state["agents"]
    assert isinstance(agents, list) and len(agents) == 1
    assert agents[0]["steps"] == 4 and agents[0]["running"] is True
    assert agents[0]["histories"]["1"]["smcs"] == 3
    assert state["last_seq"] == 11  # run + 5 obs + 5 actions


def test_rewards_may_arrive_late_or_early(session: zenoh.Session, service: SMCService) -> None:
    run = RunEvent(
        run="r", agent="a", world="toy", n_actions=4, n_sensors=5, histories=(1,), seed=1
    )
    with AgentLink(session, "a") as link:
        link.wait_for_service(CEILING_S)
        link.start(run)
        link.observe(ObsEvent(run="r", agent="a", t=0, s=1))
        link.reward(0, 1)  # before the observation that completes step 0
        link.observe(ObsEvent(run="r", agent="a", t=1, s=2))
        link.observe(ObsEvent(run="r", agent="a", t=2, s=3))
        link.reward(0, -1)  # long after
        link.reward(0, 1)  # the same reward again: a retried publish, stored once
    settle(service, 7)
    st = service.fold.state("r", "a")
    assert (st.rewards, st.penalties, st.dropped) == (1, 1, 0)
    assert service.stats.duplicates == 1
    assert replayed(service.recorder).summary() == service.fold.summary()  # type: ignore[arg-type]


def test_retries_get_the_same_action_and_count_once(
    session: zenoh.Session, service: SMCService
) -> None:
    run = RunEvent(
        run="r", agent="b", world="toy", n_actions=4, n_sensors=5, histories=(1,), seed=1
    )
    got: list[protocol.Event] = []  # type: ignore[name-defined]
    sub = session.declare_subscriber(
        protocol.key("b", "action"),
        lambda s: got.append(protocol.decode_event(s.payload.to_bytes())),
    )
    try:
        session.put(protocol.key("b", "run"), protocol.encode_event(run))
        obs = ObsEvent(run="r", agent="b", t=0, s=1)
        for _ in range(3):
            session.put(protocol.key("b", "obs"), protocol.encode_event(obs))
        session.put(protocol.key("b", "run"), protocol.encode_event(run))  # retried announce
        settle(service, 5)
        wait_until(lambda: len(got) >= 3, lambda: f"3 actions (got {len(got)})")
    finally:
        sub.undeclare()
    assert len(got) == 3 and len(set(got)) == 1
    assert service.stats.retries == 2
    kinds = [s.event.kind for s in service.recorder.read()]
    assert kinds == ["run", "obs", "action"]


def test_malformed_and_unknown_messages_are_dropped(
    session: zenoh.Session, service: SMCService
) -> None:
    for key, payload in [
        ("sct/x/obs", b"\xc1garbage"),
        ("sct/x/obs", protocol.encode_event(ObsEvent(run="nope", agent="x", t=0, s=0))),
        ("sct/x/reward", protocol.encode_event(RewardEvent(run="r", agent="x", t=0, value=1))),
        ("sct/x/control", protocol.encode({"kind": "control", "agent": "x", "command": "fly"})),
        ("sct/x/run", protocol.encode({"kind": "run", "run": "r", "agent": "x"})),
    ]:
        session.put(key, payload)
    settle(service, 5)
    assert service.stats.rejected == 5
    reasons = service.state()["rejected"]
    assert reasons["no-run"]["count"] == 2 and reasons["bad-shape"]["count"] == 1
    assert sum(r["count"] for r in reasons.values()) == 5
    assert list(service.recorder.read()) == []
    # the service still works
    with AgentLink(session, "ok") as link:
        assert run_world(ToyWorld(), link, steps=20, seed=1).steps == 20


def test_pause_and_resume(session: zenoh.Session, service: SMCService) -> None:
    with AgentLink(session, "p", timeout=0.2, retries=int(CEILING_S / 0.2)) as link:
        link.wait_for_service(CEILING_S)
        link.start(
            RunEvent(
                run="r", agent="p", world="toy", n_actions=4, n_sensors=5, histories=(1,), seed=2
            )
        )
        link.observe(ObsEvent(run="r", agent="p", t=0, s=0))
        pause = protocol.encode(protocol.Control("p", "pause").to_message())
        session.put(protocol.key("p", "control"), pause)
        settle(service, 3)
        assert link.paused.wait(CEILING_S)  # the link sees the pause too
        link.paused.clear()  # act as an adapter that did not see the pause
        link.retries = 1  # paused, the service does not answer: give up soon
        with pytest.raises(LinkError, match="no action"):
            link.observe(ObsEvent(run="r", agent="p", t=1, s=1))
        before = service.stats.received
        session.put(
            protocol.key("p", "control"),
            protocol.encode(protocol.Control("p", "resume").to_message()),
        )
        settle(service, before + 1)
    st = service.fold.state("r", "p")
    assert st.last_action is not None and st.last_action[0] == 1  # decided on resume


@pytest.mark.parametrize("name", ["arena", "pusher"])
def test_the_simulated_worlds_run_against_the_service(
    session: zenoh.Session, service: SMCService, name: str
) -> None:
    from sensorimotor.adapters.sim import make_sim_world

    world = make_sim_world(name)
    with AgentLink(session, name) as link:
        report = run_world(world, link, steps=150, seed=3, run=f"sim-{name}")
    world.close()
    assert report.steps == 150 and report.ended
    # the run ended and left the service's memory: its log is folded
    st = replayed(service.recorder).state(f"sim-{name}", name)  # type: ignore[arg-type]
    assert st.model.total_steps == 150 and st.rewards == report.rewards
    assert st.model.n_smcs(1) > 10
    assert set(st.model.object_labels) <= {"pole", "wall", "can", "box"}
    if name == "pusher":  # the ground-truth labels reached the per-object SMC sets
        assert st.model.object_labels
