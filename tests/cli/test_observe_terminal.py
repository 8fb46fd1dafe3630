"""``sct observe`` on a terminal: keys typed early are kept, actions are named, exit status."""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

from rich.console import Console

from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sensorimotor.adapters.sim.pusher import PUSHER_ACTIONS
from sensorimotor.cli.observe import main
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.cli.terminal import terminal
from tests.ports import free_port
from tests.waiting import CEILING_S, wait_for_token

RUN = RunEvent(
    run="r-key", agent="pet", world="pusher", n_actions=8, n_sensors=5, histories=(1,), seed=1
)


def test_keys_typed_before_it_is_ready_reward_the_first_step(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop = threading.Event()
    with (
        open_session(BusSettings(listen=(endpoint,))) as server,
        SMCService(server, InMemoryRecorder(), service_id="svc") as service,
        AgentLink(server, "pet") as link,
        terminal(
            ["observe", "--agent", "pet", "--wait", f"{CEILING_S:.0f}", "--connect", endpoint],
            str(tmp_path),
        ) as term,
    ):
        term.press(b"+")  # at once: the process has not even imported zenoh yet
        link.wait_for_service(CEILING_S)
        link.start(RUN)
        actions: list[int] = []

        def agent() -> None:
            t = 0
            while not stop.is_set() and t < 2000:
                actions.append(link.observe(ObsEvent(run=RUN.run, agent="pet", t=t, s=t % 5)).a)
                t += 1
                time.sleep(0.02)

        worker = threading.Thread(target=agent)
        wait_for_token(server, "sct/live/observer/**", "the observer up before the agent acts")
        worker.start()
        try:
            assert term.wait_for("reward +1 for step t=", CEILING_S), term.text
            term.press(b"q")
            assert term.finish(CEILING_S) == 0, term.text
        finally:
            stop.set()
            worker.join()
        service.wait_idle(CEILING_S)
        rewards = [s.event for s in service.recorder.read() if isinstance(s.event, RewardEvent)]
    assert len(rewards) == 1 and rewards[0].value == 1
    line = next(x for x in term.text.splitlines() if "reward +1 for step" in x)
    assert PUSHER_ACTIONS[actions[rewards[0].t]] in line  # named by its label, not a number


def test_nothing_could_be_rewarded_exits_1() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = io.StringIO()
    with open_session(BusSettings(listen=(endpoint,))):
        code = main(
            BusSettings(connect=(endpoint,)),
            "nobody",
            wait=0.3,
            stdin=io.StringIO("+\n"),
            console=Console(file=out, width=120),
        )
    assert code == 1 and "nothing could be rewarded" in out.getvalue()
