"""Benchmark of a fleet: many agents stepping at once against one service or two shards.

    .venv/bin/python bench/bench_fleet.py [--agents 1 10 100] [--steps-per-run 3000]
        [--pg postgresql+psycopg://postgres@127.0.0.1:5432/test] [--out bench/results/fleet.json]

A zenoh router (``sct router``'s router-mode session) runs in this process; the services are
``sct serve`` code in processes of their own (spawn), connected to it as clients; one driver
here steps all agents in lockstep: it publishes every agent's observation s(t), then waits for
every action a(t), timing each agent's step from its publish to its action.  Figures per
configuration: aggregate agent-steps/s and per-step latency (median, p99).  Configurations:
1, 10, 100 agents; one service, or two shards (PostgreSQL only: on SQLite one service serves a
file); the log on SQLite (a temporary file) or PostgreSQL (a fresh schema).  The baseline, in
the same run, is the same service with group commit off (one transaction per message,
``MAX_BURST = 1``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import signal
import socket
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import zenoh

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.services import protocol, service
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.daemon import main as serve

SPAWN = mp.get_context("spawn")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def shard(db: str, router: str, sid: str, burst: int) -> None:
    service.MAX_BURST = burst
    bus = BusSettings(mode="client", connect=(router,))
    raise SystemExit(serve(ServeSettings(db=db, bus=bus, service_id=sid, snapshot_every=0)))


def drive(session: zenoh.Session, n: int, steps: int, tag: str) -> dict[str, Any]:
    agents = [f"{tag}-{i}" for i in range(n)]
    arrived: dict[str, float] = {}
    want = {"t": -1}
    cond = threading.Condition()

    def on_action(sample: zenoh.Sample) -> None:
        action = protocol.decode_event(sample.payload.to_bytes())
        if isinstance(action, ActionEvent) and action.t == want["t"]:
            with cond:
                arrived.setdefault(action.agent, time.perf_counter())
                cond.notify_all()

    sub = session.declare_subscriber(f"sct/{tag}-$*/action", on_action)
    pubs = {
        (a, k): session.declare_publisher(
            protocol.key(a, k), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for a in agents
        for k in ("run", "obs")
    }
    latencies: list[float] = []
    try:
        for i, a in enumerate(agents):
            run = RunEvent(
                run="bench",
                agent=a,
                world="toy",
                n_actions=3,
                n_sensors=4,
                histories=(1, 2, 3),
                seed=i,
            )
            pubs[(a, "run")].put(protocol.encode_event(run))
        started = None
        for t in range(steps + 1):  # step 0 warms up (runs taken, publishers matched)
            with cond:
                arrived.clear()
                want["t"] = t
            sent = {}
            obs = {
                a: protocol.encode_event(ObsEvent(run="bench", agent=a, t=t, s=(t + i) % 4))
                for i, a in enumerate(agents)
            }
            deadline = time.perf_counter() + 60
            while True:
                for a in agents:
                    if a not in arrived:
                        sent.setdefault(a, time.perf_counter())
                        pubs[(a, "obs")].put(obs[a])
                with cond:
                    cond.wait_for(lambda: len(arrived) == n, 1.0 if t == 0 else 5.0)
                    if len(arrived) == n:
                        break
                if time.perf_counter() > deadline:
                    raise RuntimeError(f"step {t}: {n - len(arrived)} agents got no action")
            if t == 0:
                started = time.perf_counter()
                continue
            latencies += [arrived[a] - sent[a] for a in agents]
        assert started is not None
        seconds = time.perf_counter() - started
    finally:
        sub.undeclare()
        for p in pubs.values():
            p.undeclare()
    lat = np.array(latencies) * 1000
    return {
        "agents": n,
        "steps": steps,
        "agent_steps_per_s": round(n * steps / seconds, 1),
        "median_ms": round(float(np.median(lat)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
    }


def pg_schema(url: str) -> str:
    import psycopg

    schema = f"sct_bench_{uuid.uuid4().hex[:10]}"
    plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    sep = "&" if "?" in url else "?"
    return f"{url}{sep}options={quote(f'-csearch_path={schema}')}"


def one(db: str, shards: int, agents: int, steps: int, burst: int) -> dict[str, Any]:
    router = f"tcp/127.0.0.1:{free_port()}"
    bus = BusSettings(mode="router", listen=(router,))
    with open_session(bus) as session:
        procs = [
            SPAWN.Process(target=shard, args=(db, router, f"s{k}", burst)) for k in range(shards)
        ]
        for p in procs:
            p.start()
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                live = list(session.liveliness().get("sct/live/service/*", timeout=1.0))
                if sum(r.ok is not None for r in live) >= shards:
                    break
                time.sleep(0.2)
            return drive(session, agents, steps, f"b{uuid.uuid4().hex[:6]}")
        finally:
            for p in procs:
                if p.pid is not None and p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
                p.join(30)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--steps-per-run", type=int, default=3000, help="agent-steps per figure")
    ap.add_argument("--pg", default="postgresql+psycopg://postgres@127.0.0.1:5432/test")
    ap.add_argument("--no-pg", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("bench/results/fleet.json"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for backend in ("sqlite", *(() if args.no_pg else ("postgresql",))):
            for shards in (1, 2) if backend == "postgresql" else (1,):
                for agents in args.agents:
                    steps = max(20, args.steps_per_run // agents)
                    for burst, name in ((service.MAX_BURST, "group commit"), (1, "baseline")):
                        if backend == "sqlite":
                            db = str(Path(tmp) / f"{uuid.uuid4().hex}.db")
                        else:
                            db = pg_schema(args.pg)
                        row = {"log": backend, "shards": shards, "commit": name}
                        row |= one(db, shards, agents, steps, burst)
                        print(json.dumps(row), flush=True)
                        rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"machine": platform.platform(), "cpus": os.cpu_count(), "rows": rows}, indent=1)
        + "\n"
    )


if __name__ == "__main__":
    main()
