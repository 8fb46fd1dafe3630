"""The locked-down bus of docs/security.md, as its files say: user/password and zenoh access
control on the service's router.  An adapter may publish only its own agent's events, only
the service publishes actions and state, and a publication without rights never arrives."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sensorimotor.adapters.bridge import run_world
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusError, BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.services.toy import ToyWorld

DOCS = Path(__file__).resolve().parents[2] / "docs" / "zenoh"
PASSWORDS = dict(
    line.split(":", 1) for line in (DOCS / "users.example.txt").read_text().split() if line
)


def client(
    stack: ExitStack, endpoint: str, user: str, password: str | None = None
) -> zenoh.Session:
    settings = BusSettings(
        zenoh_config=DOCS / "client.json5",
        connect=(endpoint,),
        overrides={
            "transport/auth/usrpwd/user": user,
            "transport/auth/usrpwd/password": password or PASSWORDS[user],
        },
    )
    return stack.enter_context(open_session(settings))


@pytest.fixture
def locked(endpoint: str, tmp_path: Path) -> Iterator[tuple[SMCService, str]]:
    users = tmp_path / "users.txt"
    users.write_text((DOCS / "users.example.txt").read_text())
    settings = BusSettings(
        zenoh_config=DOCS / "service.json5",
        listen=(endpoint,),
        overrides={"transport/auth/usrpwd/dictionary_file": str(users)},
    )
    with open_session(settings) as session, SMCService(session, InMemoryRecorder()) as svc:
        yield svc, endpoint


def settled(svc: SMCService, seconds: float = 0.5) -> int:
    time.sleep(seconds)  # refused publications are silent: give them time to (not) arrive
    assert svc.wait_idle(5)
    return svc.stats.received


def start_run(link: AgentLink) -> None:
    link.wait_for_service()
    link.start(
        RunEvent(
            run=f"r-{link.agent}",
            agent=link.agent,
            world="toy",
            n_actions=3,
            n_sensors=3,
            histories=(1,),
            seed=0,
        )
    )
    link.observe(ObsEvent(run=f"r-{link.agent}", agent=link.agent, t=0, s=0))


def test_adapters_run_and_publish_only_their_own_agent(locked: tuple[SMCService, str]) -> None:
    svc, endpoint = locked
    with ExitStack() as stack:
        robot1, robot2 = client(stack, endpoint, "robot1"), client(stack, endpoint, "robot2")
        with AgentLink(robot1, "robot1", spin_s=0) as link1:
            report = run_world(ToyWorld(), link1, steps=20, seed=1)
        assert report.steps == 20 and report.ended
        link2 = stack.enter_context(AgentLink(robot2, "robot2", spin_s=0))
        start_run(link2)
        fakes: list[bytes] = []
        stack.enter_context(
            robot2.declare_subscriber(
                "sct/robot2/action", lambda s: fakes.append(s.payload.to_bytes())
            )
        )
        before = settled(svc)
        penalty = RewardEvent(run="r-robot2", agent="robot2", t=0, value=-1)
        # robot1 tries to act as robot2: a penalty, an observation, a pause, and an action
        robot1.put("sct/robot2/reward", protocol.encode_event(penalty))
        robot1.put(
            "sct/robot2/obs",
            protocol.encode_event(ObsEvent(run="r-robot2", agent="robot2", t=1, s=1)),
        )
        robot1.put(
            "sct/robot2/control", protocol.encode(protocol.Control("robot2", "pause").to_message())
        )
        robot1.put("sct/robot2/action", b"a fake action")
        # a user with no rights at all, and a wrong password
        guest = client(stack, endpoint, "guest")
        guest.put("sct/robot2/reward", protocol.encode_event(penalty))
        with pytest.raises(BusError, match=r"refused user .operator. and its password"):
            client(stack, endpoint, "operator", "wrong-password")
        assert settled(svc) == before  # none of them reached the service
        assert fakes == []  # nor robot2
        state = svc.state("robot2")["agents"][0]
        assert state["pending"] == 0 and state["t"] == 0 and not state["paused"]
        # the same penalty from the operator, who has the right, arrives and is logged
        operator = client(stack, endpoint, "operator")
        pub = operator.declare_publisher("sct/robot2/reward")
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(protocol.encode_event(penalty))
        deadline = time.monotonic() + 5
        while svc.stats.received == before and time.monotonic() < deadline:
            time.sleep(0.02)
        assert svc.wait_idle(5)
        assert svc.state("robot2")["agents"][0]["pending"] == 1  # waits for s(1), as rewards do
