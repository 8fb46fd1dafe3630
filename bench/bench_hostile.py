"""Memory of the service under hostile traffic: distinct agent keys and oversized runs.

    .venv/bin/python bench/bench_hostile.py [--agents 100000] [--out bench/results/hostile.json]

One process holds a real service (SQLite log in a temporary folder) and one zenoh session
without endpoints, so every message reaches the service's subscriber in-process.  It measures
the resident set size (``VmRSS``) before and after (1) an observation on each of ``--agents``
distinct agent keys (no run: each is rejected), (2) 20 valid-looking run events with
``n_actions = 2**20`` (refused by the run-size limit), (3) a run config of 5 MB and an
observation with an 800 KB ``raw`` (refused by the payload limit).  Issue 14 measured 268 MiB
and 389 MiB for (1) and (2) before the limits; the target for (1) is < 50 MiB.  Last, the
cost of checking: decoding an observation with the limits (``protocol.decode_event``) against
the unchecked way it was decoded before (msgspec without a type, then ``event_from_dict``), in
the same process.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec

from sct_model.events import ObsEvent, RunEvent, event_from_dict, event_to_dict
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def settle(service: SMCService, received: int) -> None:
    deadline = time.monotonic() + 600
    while service.stats.received < received and time.monotonic() < deadline:
        time.sleep(0.01)
    service.wait_idle(60)
    gc.collect()


def main(agents: int) -> dict[str, Any]:
    out: dict[str, Any] = {"agents": agents, "python": platform.python_version()}
    with (
        tempfile.TemporaryDirectory() as tmp,
        SqlLog.open(f"{tmp}/b.db") as log,
        open_session(BusSettings()) as session,
        SMCService(session, log) as svc,
    ):
        base = rss_mib()
        t0 = time.perf_counter()
        for i in range(agents):
            obs = ObsEvent(run="r", agent=f"agent{i}", t=0, s=0)
            session.put(protocol.key(obs.agent, "obs"), protocol.encode_event(obs))
        settle(svc, agents)
        out["distinct_agents"] = {
            "rss_before_mib": round(base, 1),
            "growth_mib": round(rss_mib() - base, 1),
            "seconds": round(time.perf_counter() - t0, 2),
            "rejected": svc.stats.rejected,
        }
        base = rss_mib()
        for i in range(20):
            run = RunEvent(
                run=f"big{i}",
                agent=f"big{i}",
                world="w",
                n_actions=2**20,
                n_sensors=2,
                histories=(1,),
                seed=0,
            )
            session.put(protocol.key(run.agent, "run"), protocol.encode_event(run))
        big_config = {**event_to_dict(run), "run": "cfg", "agent": "cfg", "n_actions": 2}
        big_config["config"] = {"blob": "x" * 5_000_000}
        session.put("sct/cfg/run", protocol.encode(big_config))
        raw = {
            **event_to_dict(ObsEvent(run="r", agent="raw", t=0, s=0)),
            "raw": [1.0] * 100_000,
        }
        session.put("sct/raw/obs", protocol.encode(raw))
        settle(svc, agents + 22)
        out["oversized"] = {
            "growth_mib": round(rss_mib() - base, 1),
            "stored_events": log.last_seq(),
            "rejected": svc.state()["rejected"],
        }
    out["decode_obs_us"] = decode_cost()
    return out


def decode_cost(n: int = 50_000) -> dict[str, float]:
    """Microseconds per observation decoded, with the limits and without (best of 5)."""
    payload = protocol.encode_event(ObsEvent(run="r", agent="a", t=17, s=3, raw=(0.5, 1.5)))
    plain = msgspec.msgpack.Decoder()

    def checked() -> None:
        for _ in range(n):
            protocol.decode_event(payload, "a", "obs")

    def unchecked() -> None:
        for _ in range(n):
            event_from_dict(plain.decode(payload))

    times = {}
    for name, fn in (("with_limits", checked), ("without", unchecked)):
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        times[name] = round(best / n * 1e6, 2)
    times["ratio"] = round(times["with_limits"] / times["without"], 2)
    return times


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=None)
    a = parser.parse_args()
    result = main(a.agents)
    text = json.dumps(result, indent=2)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
