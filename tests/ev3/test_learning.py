"""The whole path over the bus: EV3 world -> frames -> fake brick -> physics -> profile ->
classifier -> events -> SMC service (in-process zenoh) -> actions, and the agent learns."""

from __future__ import annotations

import time
from typing import Any

import zenoh

from sct_model import Fold
from sct_model.events import ObjectEvent, ObsEvent, RewardEvent
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.services.bridge import run_world
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ev3.conftest import connect_world
from tests.waiting import CEILING_S


def test_the_ev3_adapter_learns_on_a_fake_brick_over_the_bus(
    session: zenoh.Session, fake: FakeBrick
) -> None:
    recorder = InMemoryRecorder()
    smcs: dict[int, int] = {}
    with SMCService(session, recorder, service_id="ev3-test") as service:

        def watch(t: int, _info: dict[str, Any]) -> None:
            if t in (50, 400):
                assert service.wait_idle(CEILING_S)
                smcs[t] = service.state("ev3")["agents"][0]["histories"]["1"]["smcs"]

        world = connect_world(fake)
        started = time.monotonic()
        try:
            with AgentLink(session, "ev3") as link:
                report = run_world(
                    world, link, steps=400, seed=5, run="ev3-learn", histories=(1, 2), on_step=watch
                )
        finally:
            world.close()
        elapsed = time.monotonic() - started
        with AgentLink(session, "sim") as link:  # the simulated pusher, for comparison
            sim = run_world(PusherWorld(), link, steps=400, seed=5, run="sim", histories=(1, 2))
        assert service.wait_idle(CEILING_S)
        sim_smcs = service.state("sim")["agents"][0]["histories"]["1"]["smcs"]
    assert report.steps == 400 and report.rewards > 0 and report.penalties > 0
    assert 0 < smcs[50] < smcs[400]  # the SMC counts grow
    assert sim.rewards > 0 and 0.4 < smcs[400] / sim_smcs < 2.5  # about as many as the sim's
    events = [stored.event for stored in recorder.read() if stored.event.agent == "ev3"]
    obs = [e for e in events if isinstance(e, ObsEvent)]
    assert len(obs) == 401 and {e.s for e in obs} >= {0, 3, 4}
    assert all(e.raw is not None and len(e.raw) >= 5 for e in obs)  # the profile, kept
    assert sum(isinstance(e, RewardEvent) and e.value == 1 for e in events) == report.rewards
    placed = sum(isinstance(e, ObjectEvent) for e in events)  # the experimenter's objects
    assert 1 <= placed <= len(fake.body.placed)
    assert {e.object for e in obs} <= {"can", "box"}
    fold = Fold(verify=True)
    for stored in recorder.read():
        fold.apply(stored.event)
    assert fold.verify_stats()["share"] == 1.0  # the log replays to the same decisions
    live = service.fold.summary()["agents"]  # ended runs left memory (services/gone.py)
    for run in fold.summary()["agents"]:
        assert run in live or service.host.gone.get(run["run"], run["agent"]) is not None
    print(
        f"EV3 adapter on the fake brick: {report.steps / elapsed:.0f} steps/s over the bus; "
        f"SMCs (h=1) after 400 steps: {smcs[400]} (the simulated pusher: {sim_smcs})"
    )
