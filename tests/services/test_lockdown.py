"""The locked-down bus of docs/security.md, as its files say: user/password and zenoh access
control on the service's router.  An adapter may publish only its own agent's events, only
the service publishes actions and state, and a publication without rights never arrives."""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusError, BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ports import free_port
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until

DOCS = Path(__file__).resolve().parents[2] / "docs" / "zenoh"
PASSWORDS = dict(
    line.split(":", 1) for line in (DOCS / "users.example.txt").read_text().split() if line
)


@dataclass(frozen=True)
class Bus:
    """The locked-down bus under test: over TCP, or over TLS with a certificate made here."""

    svc: SMCService
    connect: str
    client_overrides: dict[str, object] = field(default_factory=dict)


def client(stack: ExitStack, bus: Bus, user: str, password: str | None = None) -> zenoh.Session:
    settings = BusSettings(
        zenoh_config=DOCS / "client.json5",
        connect=(bus.connect,),
        overrides={
            **bus.client_overrides,
            "transport/auth/usrpwd/user": user,
            "transport/auth/usrpwd/password": password or PASSWORDS[user],
        },
    )
    return stack.enter_context(open_session(settings))


def make_certificates(folder: Path) -> tuple[Path, Path, Path]:
    """A test CA and a certificate for localhost signed by it (openssl): ca, cert, key."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl to make a TLS certificate")
    ca, ca_key = folder / "ca.pem", folder / "ca.key"
    cert, key, csr = folder / "server.pem", folder / "server.key", folder / "server.csr"
    ext = folder / "ext.cnf"
    ext.write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth\n"
    )
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for cmd in (
        [
            "req",
            "-x509",
            *ec,
            "-keyout",
            ca_key,
            "-out",
            ca,
            "-days",
            "2",
            "-subj",
            "/CN=sct test CA",
        ],
        ["req", *ec, "-keyout", key, "-out", csr, "-subj", "/CN=localhost"],
        [
            "x509",
            "-req",
            "-in",
            csr,
            "-CA",
            ca,
            "-CAkey",
            ca_key,
            "-CAcreateserial",
            "-out",
            cert,
            "-days",
            "2",
            "-extfile",
            ext,
        ],
    ):
        subprocess.run(["openssl", *map(str, cmd)], check=True, capture_output=True)
    return ca, cert, key


@pytest.fixture(params=["tcp", "tls"])
def locked(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Bus]:
    users = tmp_path / "users.txt"
    users.write_text((DOCS / "users.example.txt").read_text())
    port = free_port()
    overrides: dict[str, object] = {"transport/auth/usrpwd/dictionary_file": str(users)}
    client_overrides: dict[str, object] = {}
    if request.param == "tls":
        ca, cert, key = make_certificates(tmp_path)
        overrides["transport/link/tls/listen_certificate"] = str(cert)
        overrides["transport/link/tls/listen_private_key"] = str(key)
        client_overrides["transport/link/tls/root_ca_certificate"] = str(ca)
        listen, connect = f"tls/127.0.0.1:{port}", f"tls/localhost:{port}"
    else:
        listen = connect = f"tcp/127.0.0.1:{port}"
    settings = BusSettings(
        zenoh_config=DOCS / "service.json5", listen=(listen,), overrides=overrides
    )
    with open_session(settings) as session, SMCService(session, InMemoryRecorder()) as svc:
        yield Bus(svc, connect, client_overrides)


def settled(svc: SMCService, seconds: float = 0.5) -> int:
    time.sleep(seconds)  # refused publications are silent: give them time to (not) arrive
    assert svc.wait_idle(CEILING_S)
    return svc.stats.received


def start_run(link: AgentLink) -> None:
    link.wait_for_service(CEILING_S)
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


def test_adapters_run_and_publish_only_their_own_agent(locked: Bus) -> None:
    svc, bus = locked.svc, locked
    with ExitStack() as stack:
        robot1, robot2 = client(stack, bus, "robot1"), client(stack, bus, "robot2")
        with AgentLink(robot1, "robot1", spin_s=0) as link1:
            link1.wait_for_service(CEILING_S)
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
        guest = client(stack, bus, "guest")
        guest.put("sct/robot2/reward", protocol.encode_event(penalty))
        with pytest.raises(BusError, match=r"refused user .operator. and its password"):
            client(stack, bus, "operator", "wrong-password")
        assert settled(svc) == before  # none of them reached the service
        assert fakes == []  # nor robot2
        state = svc.state("robot2")["agents"][0]
        assert state["pending"] == 0 and state["t"] == 0 and not state["paused"]
        # the same penalty from the operator, who has the right, arrives and is logged
        operator = client(stack, bus, "operator")
        pub = operator.declare_publisher("sct/robot2/reward")
        wait_until(lambda: pub.matching_status.matching, "the service subscribes to rewards")
        pub.put(protocol.encode_event(penalty))
        wait_until(lambda: svc.stats.received > before, "the operator's penalty arrives")
        assert svc.wait_idle(CEILING_S)
        assert svc.state("robot2")["agents"][0]["pending"] == 1  # waits for s(1), as rewards do


def test_over_tls_a_client_without_the_ca_cannot_connect(locked: Bus) -> None:
    if not locked.client_overrides:
        pytest.skip("the TCP variant has no certificate")
    plain = Bus(locked.svc, locked.connect)  # no root CA: the router's certificate is unknown
    with ExitStack() as stack, pytest.raises(BusError, match="Unable to connect"):
        client(stack, plain, "robot1")
