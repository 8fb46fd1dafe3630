"""A hung shard (SIGSTOP) loses its agents: the database ends its silent session after the
owner timeout, which frees its locks; the other shard takes the robot over and the run
completes; woken up (SIGCONT), the hung shard finds its connection gone and stops (exit 1)
instead of answering an agent it no longer owns."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from sct_model.events import EndEvent
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.ownership import owners
from sensorimotor.store.log import SqlLog
from tests.fleet import procs
from tests.fleet.test_fleet import stop, wait_for_services
from tests.ports import free_port
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until

STEPS = 300
TIMEOUT_S = 2


def shard(db: str, router: str, sid: str, log: Path) -> subprocess.Popen[bytes]:
    cmd = [*procs.SCT, "serve", "--db", db, "--id", sid, "--snapshot-every", "0"]
    cmd += ["--owner-timeout", str(TIMEOUT_S), "--mode", "client", "--connect", router]
    with log.open("wb") as err:
        return subprocess.Popen(cmd, stderr=err)


def _ended(log: SqlLog) -> bool:
    return any(isinstance(stored.event, EndEvent) for stored in log.read())


def test_a_hung_shard_loses_its_robot_and_stops_when_it_wakes(pg_url: str, tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    with SqlLog.open(pg_url):
        pass
    router = procs.router(router_ep, tmp_path / "router.log")
    wait_for_services(router_ep, 0)
    first = shard(pg_url, router_ep, "first", tmp_path / "first.log")
    second: subprocess.Popen[bytes] | None = None
    report: dict[str, Any] = {}
    try:
        wait_for_services(router_ep, 1)

        reached, go_on = threading.Event(), threading.Event()

        def halfway(t: int, _info: object) -> None:
            if t == STEPS // 3:  # the robot waits here until its owner is paused
                reached.set()
                go_on.wait(CEILING_S)

        def robot() -> None:
            try:
                with (
                    open_session(BusSettings(mode="client", connect=(router_ep,))) as session,
                    AgentLink(session, "r1", timeout=0.5, give_up_after=CEILING_S) as link,
                ):
                    link.wait_for_service(CEILING_S)
                    r = run_world(
                        ToyWorld(), link, steps=STEPS, seed=5, run="hung", on_step=halfway
                    )
                report.update(steps=r.steps, ended=r.ended)
            except Exception as exc:
                report.update(error=f"{type(exc).__name__}: {exc}")

        driver = threading.Thread(target=robot)
        driver.start()
        with SqlLog.open(pg_url, create=False) as log:
            assert reached.wait(CEILING_S)
            assert owners(log, ["r1"]) == {"r1": "first"}
            second = shard(pg_url, router_ep, "second", tmp_path / "second.log")
            wait_for_services(router_ep, 2)
            first.send_signal(signal.SIGSTOP)
            paused = time.monotonic()
            go_on.set()
            driver.join(CEILING_S)
            assert not driver.is_alive()
            took = time.monotonic() - paused
            assert report.get("steps") == STEPS, report
            # its end is in the log (the link's own check gives up after 2 s: under load the
            # state query may still miss it)
            wait_until(lambda: _ended(log), "the end of the run in the log", every=0.1)
            assert owners(log, ["r1"]) == {"r1": "second"}
        # the run went on within the owner timeout and a few retries (about 10 s on a quiet
        # machine), long before the link would give up
        assert took < TIMEOUT_S + 60, f"the run took {took:.1f} s after the pause"
        first.send_signal(signal.SIGCONT)
        assert first.wait(CEILING_S) == 1
        assert stop(second) == 0
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait(10)
        stop(router)
    said = (tmp_path / "first.log").read_text()
    assert "other shards may own its agents now and it answers none" in said, said[-2000:]
    assert "Traceback" not in said
    assert "taken: run hung goes on" in (tmp_path / "second.log").read_text()
    verified = subprocess.run(
        [*procs.SCT, "replay", "--db", pg_url, "--verify", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(verified.stdout)["determinism"]["share"] == 1.0
