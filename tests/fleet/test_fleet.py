"""The fleet over TCP loopback: one `sct router`, two `sct serve` shards on one PostgreSQL log,
20 simulated robots in 4 adapter processes; the service that owns the most robots is killed
(SIGKILL) mid-run.  Every robot's run completes, `sct replay --verify` gives 100 %, and every
agent's model equals a single-service run with the same seeds."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest

from sct_model import Fold
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusError, BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.ownership import owners
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.replay import replay
from tests.fleet import procs
from tests.ports import free_port
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, tokens, wait_until

ROBOTS, PROCESSES, STEPS = 20, 4, 150

pytestmark = pytest.mark.slow


def models(fold: Fold) -> dict[tuple[str, str], dict[str, object]]:
    return {
        (a["run"], a["agent"]): {k: v for k, v in a.items() if k != "belief"}
        for a in fold.summary()["agents"]
    }


def single_service_models() -> dict[tuple[str, str], dict[str, object]]:
    """The same robots, seeds and steps, one after another on one in-process service."""
    with (
        open_session(BusSettings()) as session,
        SMCService(session, InMemoryRecorder()) as svc,
    ):
        for i in range(ROBOTS):
            with AgentLink(session, procs.robot_name(i), spin_s=0) as link:
                run_world(ToyWorld(), link, steps=STEPS, seed=i, run=procs.run_name(i))
        assert svc.wait_idle(CEILING_S)
        return models(replay(svc.recorder, progress=False).fold)  # (ended runs: the log's)


def wait_for_services(router: str, count: int) -> None:
    """Wait until the router answers and ``count`` services' liveliness tokens are behind it."""

    def up() -> bool:
        try:
            with open_session(BusSettings(mode="client", connect=(router,))) as s:
                wait_until(
                    lambda: len(tokens(s, "sct/live/service/*")) >= count,
                    f"{count} services behind the router",
                    every=0.2,
                )
                return True
        except BusError:  # the router is not up yet
            return False

    wait_until(up, f"the router at {router}", every=0.2)


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(CEILING_S)


def test_two_shards_behind_a_router_one_killed(pg_url: str, tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    with SqlLog.open(pg_url):  # the log exists before the shards race to make it
        pass
    router = procs.router(router_ep, tmp_path / "router.log")
    wait_for_services(router_ep, 0)  # the router first: a client does not wait for it
    services = {
        sid: procs.service(pg_url, router_ep, sid, tmp_path / f"{sid}.log")
        for sid in ("shard-a", "shard-b")
    }
    adapters: list[subprocess.Popen[bytes]] = []
    try:
        wait_for_services(router_ep, 2)
        per = ROBOTS // PROCESSES
        outs = [tmp_path / f"robots{p}.json" for p in range(PROCESSES)]
        for p, out in enumerate(outs):
            cmd = [sys.executable, "-m", "tests.fleet.procs", router_ep, str(p * per)]
            adapters.append(subprocess.Popen([*cmd, str(per), str(STEPS), str(out)]))
        # mid-run: about a third of the events logged, kill the shard that owns the most
        agents = [procs.robot_name(i) for i in range(ROBOTS)]
        with SqlLog.open(pg_url, create=False) as log:
            wait_until(
                lambda: log.last_seq() >= ROBOTS * STEPS,
                f"{ROBOTS * STEPS} events logged before the kill",
                every=0.05,
            )
            owned = owners(log, agents)
            by_shard = {sid: [a for a, o in owned.items() if o == sid] for sid in services}
            victim = max(by_shard, key=lambda sid: len(by_shard[sid]))
            survivor = next(sid for sid in services if sid != victim)
            assert by_shard[victim], f"no shard owns a robot yet: {owned}"
            killed = time.time()
            services[victim].kill()
            services[victim].wait(CEILING_S)
            for proc in adapters:
                assert proc.wait(CEILING_S) == 0
            after = owners(log, agents)
        for out in outs:
            result = json.loads(out.read_text())
            assert result["errors"] == []
            for report in result["reports"].values():
                assert report["steps"] == STEPS and report["ended"], report
        assert sum(len(json.loads(o.read_text())["reports"]) for o in outs) == ROBOTS
        # the killed shard's robots were taken over by the survivor
        assert all(after[a] == survivor for a in by_shard[victim]), after
        assert stop(services[survivor]) == 0
    finally:
        for proc in [*adapters, *services.values()]:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        stop(router)
    # it said which runs it took over, each within seconds of the kill
    taken = [
        line
        for line in (tmp_path / f"{survivor}.log").read_text().splitlines()
        if "taken: run" in line
    ]
    assert len(taken) == len(by_shard[victim]), taken
    last = datetime.strptime(taken[-1][:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
    # within seconds (under 2 s on a quiet machine; the ceiling allows for a busy one)
    assert last - killed < 20.0, f"the last robot was taken {last - killed:.1f} s after the kill"
    verified = subprocess.run(
        [*procs.SCT, "replay", "--db", pg_url, "--verify", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(verified.stdout)["determinism"]["share"] == 1.0
    assert models(replay(pg_url, progress=False).fold) == single_service_models()
