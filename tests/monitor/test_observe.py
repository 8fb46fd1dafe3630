"""``sct observe`` without a terminal: lines of + and - become rewards the service folds."""

from __future__ import annotations

import argparse
import io
import threading
import time

import pytest
import zenoh
from rich.console import Console

import sensorimotor.cli.observe as observe_cli
from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sensorimotor.cli.observe import Observer, main, parse_line, run_lines
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ports import free_endpoint
from tests.waiting import CEILING_S, wait_until

RUN = RunEvent(
    run="r-obs", agent="pet", world="pusher", n_actions=8, n_sensors=5, histories=(1, 2), seed=1
)


def quiet() -> tuple[Console, io.StringIO]:
    out = io.StringIO()
    return Console(file=out, width=120), out


def settle(service: SMCService, rewards: int, penalties: int = 0) -> None:
    def folded() -> tuple[int, int]:
        service.wait_idle(CEILING_S)
        st = service.fold.state(RUN.run, RUN.agent)
        return (st.rewards, st.penalties)

    wait_until(
        lambda: folded() == (rewards, penalties),
        lambda: f"the service folded {folded()}, not {(rewards, penalties)}",
    )


def test_parse_line() -> None:
    assert parse_line("+") == (1, None) and parse_line("r") == (1, None)
    assert parse_line("- 41") == (-1, 41) and parse_line("p") == (-1, None)
    assert parse_line("x") is None and parse_line("") is None
    with pytest.raises(ValueError, match="step 'x'"):
        parse_line("+ x")


def test_lines_reward_the_last_step_and_the_service_folds_it(session: zenoh.Session) -> None:
    console, out = quiet()
    with (
        SMCService(session, InMemoryRecorder(), service_id="svc") as service,
        Observer(session, "pet", ident="person") as observer,
        AgentLink(session, "pet") as link,
    ):
        assert run_lines(observer, ["+"], console) == (1, 0)  # nothing to reward yet
        assert "no step of agent 'pet' seen yet" in out.getvalue()
        link.wait_for_service(CEILING_S)
        link.start(RUN)
        time.sleep(0.05)
        action = link.observe(ObsEvent(run=RUN.run, agent="pet", t=0, s=1))
        step = observer.wait_for_step(CEILING_S)
        assert step is not None and (step.run, step.t, step.a) == (RUN.run, 0, action.a)
        tokens = list(session.liveliness().get("sct/live/observer/**", timeout=1.0))
        assert [str(r.ok.key_expr) for r in tokens if r.ok] == ["sct/live/observer/person"]
        # a reward for step 0 while it is in progress, a second one refused, then a penalty
        assert run_lines(observer, ["+", "r", "-", "q", "+"], console) == (3, 2)
        link.observe(ObsEvent(run=RUN.run, agent="pet", t=1, s=2))  # completes step 0
        settle(service, rewards=1, penalties=1)
        logged = [s.event for s in service.recorder.read() if isinstance(s.event, RewardEvent)]
        assert sorted(e.value for e in logged) == [-1, 1] and {e.t for e in logged} == {0}
    text = out.getvalue()
    assert f"reward +1 for step t=0 ({observer.labels.action(action.a)}) of run r-obs" in text
    assert "step 0 already has a reward from here" in text
    assert observer.labels.action(1) == "hard left"  # from the run event it saw


def test_observe_main_over_tcp(session: zenoh.Session) -> None:
    """The command's own path: its own session connects to the service's, stdin is a pipe."""
    endpoint = free_endpoint()
    console, out = quiet()
    codes: list[int] = []
    with (
        open_session(BusSettings(listen=(endpoint,))) as server,
        SMCService(server, InMemoryRecorder(), service_id="svc") as service,
        AgentLink(server, "pet") as link,
    ):
        link.wait_for_service(CEILING_S)
        link.start(RUN)
        thread = threading.Thread(
            target=lambda: codes.append(
                main(
                    BusSettings(connect=(endpoint,)),
                    "pet",
                    wait=CEILING_S,
                    stdin=io.StringIO("-\n"),
                    console=console,
                )
            )
        )
        thread.start()
        t = 0
        while thread.is_alive() and t < 20_000:  # the agent runs until the person has spoken
            link.observe(ObsEvent(run=RUN.run, agent="pet", t=t, s=t % 5))
            t += 1
            time.sleep(0.005)
        thread.join(CEILING_S)
        link.observe(ObsEvent(run=RUN.run, agent="pet", t=t, s=0))  # completes the last step
        settle(service, rewards=0, penalties=1)
    assert codes == [0] and "penalty -1 for step t=" in out.getvalue()


def test_register_connects_to_the_default_endpoint() -> None:
    p = argparse.ArgumentParser(prog="sct")
    observe_cli.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["observe", "--agent", "pet"])
    assert args.agent == "pet" and args.func is observe_cli.run
    from sensorimotor.cli.busargs import settings_from_args

    assert settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,)).connect == (
        DEFAULT_ENDPOINT,
    )
