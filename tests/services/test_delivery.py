"""How messages reach the service's worker and actions reach the link: polled or handed over,
the same run is learned; stopping finishes what arrived; wait_idle covers what came before."""

from __future__ import annotations

import pytest
import zenoh

from sct_model.events import Event, ObsEvent, RunEvent
from sensorimotor.cli.main import main as sct
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S


def one_run(session: zenoh.Session, spin_s: float) -> list[Event]:
    recorder = InMemoryRecorder()
    with (
        SMCService(session, recorder, service_id=f"spin-{spin_s}", spin_s=spin_s) as service,
        AgentLink(session, "toy1", spin_s=spin_s) as link,
    ):
        report = run_world(ToyWorld(), link, steps=300, seed=2, run="r-deliver")
        assert service.wait_idle(CEILING_S)
    assert report.steps == 300 and link.resent == 0
    return [stored.event for stored in recorder.read()]


def test_polled_and_handed_over_delivery_log_the_same_run(session: zenoh.Session) -> None:
    polled = one_run(session, 0.002)
    handed = one_run(session, 0.0)
    assert len(polled) > 600  # run, 301 observations and actions, rewards, end
    assert polled == handed  # the same decisions, whichever way the messages travel


@pytest.mark.parametrize("spin_s", [0.0, 0.002])
def test_stop_handles_every_message_that_arrived_before_it(
    session: zenoh.Session, spin_s: float
) -> None:
    recorder = InMemoryRecorder()
    run = RunEvent(
        run="r-stop", agent="toy1", world="toy", n_actions=4, n_sensors=5, histories=(1,), seed=0
    )
    service = SMCService(session, recorder, spin_s=spin_s).start()
    session.put(protocol.key("toy1", "run"), protocol.encode_event(run))
    for t in range(200):  # same-session puts land in the service's channel at once
        obs = ObsEvent(run="r-stop", agent="toy1", t=t, s=t % 5)
        session.put(protocol.key("toy1", "obs"), protocol.encode_event(obs))
    service.stop()
    assert service.stats.received == 201
    assert service.stats.actions == 200
    assert len(list(recorder.read())) == 401  # the run, each observation and its action
    assert service.wait_idle(CEILING_S)  # stopped: nothing to wait for


@pytest.mark.parametrize("value", ["-1", "1e6", "soon"])
def test_serve_refuses_a_bad_spin_time(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        sct(["serve", "--spin-ms", value])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--spin-ms" in err and ("allowed: 0 to 1000" in err or "not a number" in err)
