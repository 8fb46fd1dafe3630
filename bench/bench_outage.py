"""Issue 14's outage, as it was reported: the service is killed for 8 s in the middle of a run.

    .venv/bin/python bench/bench_outage.py [--outage 8] [--steps 600] [--out FILE.json]

``sct serve`` runs as its own process (SQLite log in a temporary folder); the adapter is a
real link with its default settings (first timeout 2 s, backoff, give up after 5 minutes)
over TCP loopback.  At step 200 the service is SIGKILLed and started again ``--outage``
seconds later; the run must reach its last step and end, and its log must fold with every
decision recomputed equal.  Before issue 14 the link gave up after 6 tries of 2 s and the run
stayed open.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from sensorimotor.adapters.sim import make_sim_world
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.store.replay import replay


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def main(outage: float, steps: int) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        db = str(Path(tmp) / "outage.db")
        cmd = [
            sys.executable,
            "-m",
            "sensorimotor.cli.main",
            "serve",
            "--db",
            db,
            "--listen",
            endpoint,
            "--log-level",
            "warning",
        ]
        procs = [subprocess.Popen(cmd)]
        marks: dict[str, float] = {}

        def restart() -> None:
            procs.append(subprocess.Popen(cmd))
            marks["restarted"] = time.monotonic()

        def on_step(t: int, _info: dict[str, Any]) -> None:
            if t == 200 and "killed" not in marks:
                procs[-1].send_signal(signal.SIGKILL)
                procs[-1].wait()
                marks["killed"] = time.monotonic()
                threading.Timer(outage, restart).start()
            if "restarted" in marks and "resumed" not in marks:
                marks["resumed"] = time.monotonic()

        started = time.monotonic()
        try:
            with (
                open_session(BusSettings(connect=(endpoint,))) as session,
                AgentLink(session, "outage") as link,
            ):
                link.wait_for_service(30)
                report = run_world(
                    make_sim_world("arena"),
                    link,
                    steps=steps,
                    seed=1,
                    run="outage",
                    on_step=on_step,
                )
        finally:
            procs[-1].send_signal(signal.SIGTERM)
            code = procs[-1].wait(30)
        folded = replay(db, verify=True, progress=False).fold
        return {
            "outage_s": outage,
            "steps": report.steps,
            "ended": report.ended,
            "retries": report.retries,
            "service_exit": code,
            "killed_to_resumed_s": round(marks["resumed"] - marks["killed"], 2),
            "restart_to_resumed_s": round(marks["resumed"] - marks["restarted"], 2),
            "wall_s": round(time.monotonic() - started, 2),
            "decisions_equal_share": folded.verify_stats()["share"],
        }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outage", type=float, default=8.0)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--out", type=Path, default=None)
    a = parser.parse_args()
    text = json.dumps(main(a.outage, a.steps), indent=2)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
