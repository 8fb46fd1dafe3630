"""A real agent's step while others hammer the state query, and the memory of many keys.

    .venv/bin/python bench/bench_state.py [--agents 2000] [--steps 400] [--loops 4]
        [--keys 0] [--out bench/results/state.json]

``sct serve`` runs in a process of its own (a SQLite log in a temporary folder), listening
on a loopback TCP port; everything else connects to it as zenoh clients.  First ``--agents``
agents each start a run and take one step (they stay in memory, idle).  Then one agent steps
``--steps`` times (publish s(t), wait for a(t): the round trip is the step), first alone
(the baseline) and then while ``--loops`` processes each ask ``sct/*/state`` in a loop as
fast as they are answered.  The JSON has the median and p99 step of both phases, their ratio,
and how many queries were answered and refused, with the sizes of the replies.
``--keys N``: then N observations on N distinct keys (no run: each refused) and the serve
process's resident memory before and after (``VmRSS`` from /proc), the figure of
docs/security.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sct_model.events import ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink

SPAWN = mp.get_context("spawn")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def client(endpoint: str) -> BusSettings:
    return BusSettings(mode="client", connect=(endpoint,))


def wait_listening(endpoint: str, timeout: float = 60.0) -> None:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def ask_loop(endpoint: str, seconds: float, out: Any) -> None:
    """Ask ``sct/*/state`` again and again for ``seconds``; put (asked, answered, bytes)."""
    asked = answered = size = 0
    with open_session(client(endpoint)) as session:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            asked += 1
            for reply in session.get(protocol.key("*", "state"), timeout=2.0):
                if reply.ok is not None:
                    answered += 1
                    size = max(size, len(reply.ok.payload.to_bytes()))
    out.put((asked, answered, size))


def populate(endpoint: str, agents: int) -> None:
    with open_session(client(endpoint)) as session:
        for i in range(agents):
            a = f"idle-{i:06d}"
            run = RunEvent(
                run="r", agent=a, world="w", n_actions=4, n_sensors=3, histories=(1, 2), seed=i
            )
            session.put(protocol.key(a, "run"), protocol.encode_event(run))
            obs = ObsEvent(run="r", agent=a, t=0, s=i % 3)
            session.put(protocol.key(a, "obs"), protocol.encode_event(obs))
        time.sleep(0.5)


def steps_of(link: AgentLink, run: str, first: int, steps: int) -> list[float]:
    took = []
    for t in range(first, first + steps):
        began = time.perf_counter()
        link.observe(ObsEvent(run=run, agent=link.agent, t=t, s=t % 3))
        took.append((time.perf_counter() - began) * 1000)
    return took


def summary(ms: list[float]) -> dict[str, float]:
    ordered = sorted(ms)
    return {
        "median_ms": round(statistics.median(ordered), 3),
        "p99_ms": round(ordered[int(0.99 * (len(ordered) - 1))], 3),
        "max_ms": round(ordered[-1], 3),
    }


def main(agents: int, steps: int, loops: int, keys: int) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out: dict[str, Any] = {
        "agents": agents,
        "steps": steps,
        "loops": loops,
        "python": platform.python_version(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *(sys.executable, "-m", "sensorimotor.cli.main", "serve", "--db", f"{tmp}/s.db"),
            *("--listen", endpoint, "--max-agents", str(agents + 10), "--runs-per-key", "0"),
            *("--log-level", "warning", "--snapshot-every", "0"),
        ]
        serve = subprocess.Popen(cmd)
        try:
            wait_listening(endpoint)
            with open_session(client(endpoint)) as session, AgentLink(session, "robot") as link:
                link.wait_for_service(30)
                populate(endpoint, agents)
                run = RunEvent(
                    run="bench", agent="robot", world="w", n_actions=4, n_sensors=3,
                    histories=(1, 2, 3), seed=1,
                )  # fmt: skip
                link.start(run)
                steps_of(link, "bench", 0, 20)  # warm
                out["alone"] = summary(steps_of(link, "bench", 20, steps))
                results = SPAWN.Queue()
                askers = [
                    SPAWN.Process(target=ask_loop, args=(endpoint, 3600.0, results))
                    for _ in range(loops)
                ]
                for p in askers:
                    p.start()
                time.sleep(3.0)  # the loops are asking
                loaded = steps_of(link, "bench", 20 + steps, steps)
                for p in askers:
                    p.terminate()
                out["with_queries"] = summary(loaded)
                out["ratio_median"] = round(
                    out["with_queries"]["median_ms"] / out["alone"]["median_ms"], 2
                )
                replies = list(session.get(protocol.key("*", "state"), timeout=5.0))
                page = protocol.decode(replies[0].ok.payload.to_bytes()) if replies else {}
                out["reply_bytes"] = len(replies[0].ok.payload.to_bytes()) if replies else 0
                out["page_agents"] = len(page.get("agents", []))
                out["state_rate_refused"] = page.get("rejected", {}).get("state-rate", {})
                if keys:
                    before = rss_mib(serve.pid)
                    for i in range(keys):
                        a = f"k{i:07d}"
                        obs = ObsEvent(run="x", agent=a, t=0, s=0)
                        session.put(protocol.key(a, "obs"), protocol.encode_event(obs))
                    time.sleep(2.0)
                    steps_of(link, "bench", 20 + 2 * steps, 5)  # all of them handled
                    out["keys"] = {
                        "keys": keys,
                        "rss_before_mib": round(before, 1),
                        "growth_mib": round(rss_mib(serve.pid) - before, 1),
                    }
        finally:
            serve.terminate()
            serve.wait(60)
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--loops", type=int, default=4)
    parser.add_argument("--keys", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    a = parser.parse_args()
    result = main(a.agents, a.steps, a.loops, a.keys)
    text = json.dumps(result, indent=2)
    print(text)
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
