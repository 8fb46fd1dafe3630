"""Adapters ride out outages, a restarted adapter continues its run, and silent runs end."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import zenoh

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.services.bridge import BridgeReport, RunRefused, run_world
from sensorimotor.services.limits import Limits
from sensorimotor.services.link import AgentLink, LinkError
from sensorimotor.services.parking import LogParking
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until


def test_a_run_rides_out_a_service_outage(session: zenoh.Session, tmp_path: Path) -> None:
    """The service is stopped for 3 s (15 times the link's first timeout, more than the old
    fixed 6 tries gave) and restarted from its log: the run goes on to its end."""
    with SqlLog.open(str(tmp_path / "o.db")) as log:
        service = SMCService(session, log, service_id="first").start()
        reports: list[BridgeReport] = []
        with AgentLink(session, "o", timeout=0.2, give_up_after=CEILING_S, spin_s=0) as link:
            worker = threading.Thread(
                target=lambda: reports.append(run_world(ToyWorld(), link, steps=400, seed=3))
            )
            worker.start()
            wait_until(lambda: service.stats.actions >= 50, "50 actions before the outage")
            service.stop()
            time.sleep(3.0)  # the outage itself (not a wait for anything)
            restarted = SMCService(session, log, replay(log).fold, service_id="second").start()
            worker.join(CEILING_S)
            restarted.stop()
        assert reports and reports[0].steps == 400 and reports[0].ended
        assert reports[0].retries >= 3
        assert replay(log, verify=True, use_snapshots=False).fold.verify_stats()["share"] == 1.0


def test_giving_up_says_what_it_waited_for(session: zenoh.Session) -> None:
    with AgentLink(session, "alone", timeout=0.05, give_up_after=0.3) as link:
        link.run = "r"
        with pytest.raises(LinkError, match=r"no action for alone t=0 after \d+ tries in 0 s"):
            link.observe(ObsEvent(run="r", agent="alone", t=0, s=0))


def test_a_restarted_adapter_continues_its_run_and_an_ended_one_is_refused(
    session: zenoh.Session, tmp_path: Path
) -> None:
    with SqlLog.open(str(tmp_path / "c.db")) as log, SMCService(session, log) as service:
        world = ToyWorld()
        with AgentLink(session, "c", spin_s=0) as crashed:  # a process killed mid-run
            crashed.wait_for_service(CEILING_S)
            crashed.start(
                RunEvent(
                    run="same",
                    agent="c",
                    world=world.name,
                    n_actions=world.n_actions,
                    n_sensors=world.n_sensors,
                    histories=(1, 2, 3),
                    seed=0,
                )
            )
            for t in range(3):
                crashed.observe(ObsEvent(run="same", agent="c", t=t, s=0))
        with AgentLink(session, "c", spin_s=0) as other, pytest.raises(RunRefused, match="seed"):
            run_world(ToyWorld(), other, steps=5, run="same", seed=5)  # the service keeps 0
        with AgentLink(session, "c", spin_s=0) as again:
            report = run_world(ToyWorld(), again, steps=20, run="same")
        assert report.continued_from == 1 and report.ended
        assert service.state("c", run="same")["agents"][0]["episodes"] == 2
        with AgentLink(session, "c", spin_s=0) as late, pytest.raises(RunRefused, match="ended"):
            run_world(ToyWorld(), late, steps=5, run="same")
        with AgentLink(session, "c", spin_s=0) as other, pytest.raises(RunRefused, match="new"):
            run_world(ToyWorld(), other, steps=5, run="same", histories=(1,))


def test_a_silent_run_is_abandoned(session: zenoh.Session, tmp_path: Path) -> None:
    limits = Limits(abandon_after_s=0.3)
    with SqlLog.open(str(tmp_path / "a.db")) as log, SMCService(session, log, limits=limits) as svc:
        with AgentLink(session, "quiet", spin_s=0) as link:
            link.wait_for_service(CEILING_S)
            link.start(
                RunEvent(
                    run="q",
                    agent="quiet",
                    world="toy",
                    n_actions=2,
                    n_sensors=2,
                    histories=(1,),
                    seed=0,
                )
            )
            link.observe(ObsEvent(run="q", agent="quiet", t=0, s=0))
            wait_until(lambda: svc.stats.abandoned > 0, "the quiet agent abandoned", every=0.05)
        assert svc.stats.abandoned == 1
        assert ("q", "quiet") not in svc.fold.agents  # it ended: it left memory
        assert svc.state("quiet", run="q")["agents"][0]["ended"]  # folded from the log
        assert [s.event.kind for s in log.read()][-1] == "end"


def test_an_idle_agent_leaves_memory_and_comes_back_exactly(
    session: zenoh.Session, tmp_path: Path
) -> None:
    limits = Limits(idle_after_s=1.0, abandon_after_s=0)  # far above a step on a busy machine
    with SqlLog.open(str(tmp_path / "p.db")) as log:
        svc = SMCService(session, log, limits=limits, parking=LogParking(log)).start()
        try:
            world = ToyWorld()
            with AgentLink(session, "idle", spin_s=0, give_up_after=CEILING_S) as link:
                link.wait_for_service(CEILING_S)
                link.start(
                    RunEvent(
                        run="p",
                        agent="idle",
                        world=world.name,
                        n_actions=world.n_actions,
                        n_sensors=world.n_sensors,
                        histories=(1, 2),
                        seed=4,
                    )
                )
                s, _ = world.reset(seed=4)
                t = 0
                for phase in range(3):
                    for _ in range(15):
                        a = link.observe(ObsEvent(run="p", agent="idle", t=t, s=s)).a
                        s, feedback, _ = world.step(a)
                        if feedback:
                            link.reward(t, feedback)
                        t += 1
                    if (
                        phase < 2
                    ):  # idle: it leaves memory, then its next observation brings it back
                        wait_until(
                            lambda: ("p", "idle") not in svc.fold.agents,
                            "the idle agent left memory",
                        )
                link.observe(ObsEvent(run="p", agent="idle", t=t, s=s))
                assert svc.stats.parked == 2 and svc.stats.returned == 2
                wait_until(lambda: svc.stats.parked >= 3, "the idle agent parked a third time")
                assert link.run_state("p") is not None  # asked by name, it comes back
                assert svc.stats.returned == 3
                assert link.end(wait=CEILING_S)
        finally:
            svc.stop()
        verified = replay(log, verify=True, use_snapshots=False).fold
        assert verified.verify_stats()["share"] == 1.0  # every decision after a return equal
        assert verified.agents[("p", "idle")].model.total_steps == 45


def test_an_action_no_service_would_send_is_no_answer(session: zenoh.Session) -> None:
    """On an open bus a peer may answer an observation first: an action outside the run's
    actions, or one the observation's mask forbids, is skipped, and the service's is taken."""
    from sensorimotor.services import protocol

    def answer(sample: zenoh.Sample) -> None:
        obs = protocol.decode_event(sample.payload.to_bytes(), "spoofed", "obs")
        assert isinstance(obs, ObsEvent)
        for a in (99, 0, 2):  # out of range, masked, the real answer
            action = ActionEvent(run=obs.run, agent="spoofed", t=obs.t, a=a, episode=1)
            session.put(protocol.key("spoofed", "action"), protocol.encode_event(action))

    responder = session.declare_subscriber(protocol.key("spoofed", "obs"), answer)
    try:
        with AgentLink(session, "spoofed", timeout=2.0, give_up_after=CEILING_S, spin_s=0) as link:
            run = RunEvent(
                run="s",
                agent="spoofed",
                world="toy",
                n_actions=3,
                n_sensors=2,
                histories=(1,),
                seed=0,
            )
            link.start(run)
            obs = ObsEvent(run="s", agent="spoofed", t=0, s=0, mask=(False, True, True))
            assert link.observe(obs).a == 2
    finally:
        responder.undeclare()  # type: ignore[no-untyped-call]
