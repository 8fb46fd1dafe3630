"""Processes of the fleet tests: the commands (router, service) and an adapter process that
drives several simulated robots, each on its own link, over one client session."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S

SCT = [sys.executable, "-m", "sensorimotor.cli.main"]


def robot_name(i: int) -> str:
    return f"robot{i:03d}"


def run_name(i: int) -> str:
    return f"fleet-{robot_name(i)}"


def router(endpoint: str, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as err:
        return subprocess.Popen([*SCT, "router", "--listen", endpoint], stderr=err)


def service(db: str, router_endpoint: str, sid: str, log: Path) -> subprocess.Popen[bytes]:
    cmd = [*SCT, "serve", "--db", db, "--id", sid, "--snapshot-every", "0"]
    cmd += ["--mode", "client", "--connect", router_endpoint]
    with log.open("wb") as err:
        return subprocess.Popen(cmd, stderr=err)


def robots(connect: str, first: int, count: int, steps: int, out: str) -> None:
    """``count`` robots (numbers ``first``...), each one its world, link and thread; the
    report of each as JSON in ``out``."""
    reports: dict[str, Any] = {}
    errors: list[str] = []
    bus = BusSettings(mode="client", connect=(connect,))
    with open_session(bus) as session:

        def drive(i: int) -> None:
            try:
                with AgentLink(
                    session, robot_name(i), timeout=0.5, give_up_after=CEILING_S
                ) as link:
                    link.wait_for_service(CEILING_S)
                    report = run_world(ToyWorld(), link, steps=steps, seed=i, run=run_name(i))
                reports[robot_name(i)] = {
                    "steps": report.steps,
                    "rewards": report.rewards,
                    "ended": report.ended,
                }
            except Exception as exc:
                errors.append(f"{robot_name(i)}: {type(exc).__name__}: {exc}")

        threads = [threading.Thread(target=drive, args=(i,)) for i in range(first, first + count)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    Path(out).write_text(json.dumps({"reports": reports, "errors": errors}))


if __name__ == "__main__":  # python -m tests.fleet.procs CONNECT FIRST COUNT STEPS OUT
    connect, first, count, steps, out = sys.argv[1:6]
    robots(connect, int(first), int(count), int(steps), out)
