"""Benchmark of a fleet: many agents stepping at once against one service or two shards.

    .venv/bin/python bench/bench_fleet.py [--agents 1 10 100] [--steps-per-run 20000]
        [--pg postgresql+psycopg://postgres@127.0.0.1:5432/test] [--no-pg] [--no-sqlite]
        [--shards 1 2] [--commit pipelined grouped baseline] [--synchronous-commit-off]
        [--repeat 1] [--max-steps 1000] [--out bench/results/fleet.json] [--merge]
        [--limit] [--limit-out bench/results/fleet_limit.json]

A zenoh router (``sct router``'s router-mode session) runs in this process; the services are
``sct serve`` code in processes of their own (spawn), connected to it as clients, and so is
the driver, in a process of its own.  Every agent steps on its own in a closed loop: it
publishes s(t), and the moment its a(t) arrives it publishes s(t+1); so the agents are not in
lockstep, and an agent waits only on its own step.  The driver is harness and kept cheap: it
declares one publisher per agent before it starts, encodes every observation before the clock
starts, publishes the next one from the action's callback, and decodes of each action only
its agent and t (a MessagePack struct decoder that skips the other fields).  An agent whose
action does not come within a second sends its observation again (the service answers a
retry with the action it logged; at the start, before the router has matched everything).

Figures per configuration: aggregate agent-steps/s and per-step latency (publish of s(t) to
arrival of a(t); median, p99), over the window in which every agent is past its warm-up
steps and none has finished (steady state, all agents busy).  Configurations: 1, 10 and 100
agents; one service, or two shards (PostgreSQL only: on SQLite one service serves a file, so
there are no shards to share it); the log on SQLite (a temporary file) or PostgreSQL (a fresh
schema, dropped afterwards).  Commit modes, all in the same run: ``pipelined`` (the default
service: group commit, the burst's transaction committed by the service's log thread while
the worker goes on with the next burst), ``grouped`` (group commit with the worker waiting for
each commit: the service before pipelining), ``baseline`` (one transaction per message,
``ServeSettings(max_burst=1)``, as before issue 15).  ``--synchronous-commit-off`` adds
PostgreSQL rows with ``synchronous_commit = off`` (see docs/performance.md for what that risks).

``--limit`` (PostgreSQL, one agent): what one agent's step cannot beat, measured in the same
run, the configurations in turn: a bare zenoh echo through the same router (a process that
answers each observation with an action at once, no model, no log), and a bare loop of the
step's INSERT (its two rows) committed each time on the same server (one statement in
autocommit, no zenoh); the limit is 1 / (1/echo + 1/commit loop), and the agent's figure is
given as a ratio to it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import queue
import signal
import socket
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import quote

import msgspec
import numpy as np
import zenoh

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.services import protocol, service
from sensorimotor.services.bus import BusSettings, open_session, undeclare_all
from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.daemon import main as serve
from sensorimotor.store.log import SqlLog
from sensorimotor.store.sqltext import COLUMNS

SPAWN = mp.get_context("spawn")
WARM_STEPS = 5
"""Steps of each agent before the window opens (runs taken, publishers matched, caches)."""
MODES = {
    "pipelined": (service.MAX_BURST, True),
    "grouped": (service.MAX_BURST, False),
    "baseline": (1, False),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def shard(db: str, router: str, sid: str, burst: int, pipeline: bool) -> None:
    bus = BusSettings(mode="client", connect=(router,))
    settings = ServeSettings(
        db=db, bus=bus, service_id=sid, snapshot_every=0, max_burst=burst, pipeline=pipeline
    )
    raise SystemExit(serve(settings))


class _Action(msgspec.Struct):
    agent: str
    t: int


def driver(router: str, n: int, steps: int, tag: str, out: Any) -> None:
    """The agents' side, in a process of its own; puts its raw timings on ``out``."""
    bus = BusSettings(mode="client", connect=(router,))
    agents = [f"{tag}-{i}" for i in range(n)]
    last = WARM_STEPS + steps - 1
    obs = [
        [
            protocol.encode_event(ObsEvent(run="bench", agent=a, t=t, s=(t + i) % 4))
            for i, a in enumerate(agents)
        ]
        for t in range(last + 1)
    ]
    index = {a: i for i, a in enumerate(agents)}
    at = [0] * n  # the step each agent waits for
    sent = [0.0] * n
    got: list[list[tuple[float, float]]] = [[] for _ in range(n)]  # (arrival, latency)
    done = threading.Event()
    finished = [0]
    decode = msgspec.msgpack.Decoder(_Action).decode
    clock = time.perf_counter
    with open_session(bus) as session:
        pubs = [
            session.declare_publisher(
                protocol.key(a, "obs"), congestion_control=zenoh.CongestionControl.BLOCK
            )
            for a in agents
        ]

        def on_action(sample: zenoh.Sample) -> None:
            now = clock()
            action = decode(sample.payload.to_bytes())
            i = index.get(action.agent)
            if i is None or action.t != at[i]:
                return  # a repeated answer to a retry
            got[i].append((now, now - sent[i]))
            if action.t == last:
                at[i] = -1
                finished[0] += 1
                if finished[0] == n:
                    done.set()
                return
            t = at[i] = action.t + 1
            sent[i] = clock()
            pubs[i].put(obs[t][i])

        sub = session.declare_subscriber(f"sct/{tag}-$*/action", on_action)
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
                session.put(protocol.key(a, "run"), protocol.encode_event(run))
            seen = [-2] * n
            cpu = time.process_time()
            for i in range(n):
                sent[i] = clock()
                pubs[i].put(obs[0][i])
            deadline = time.monotonic() + 120
            while not done.wait(1.0):  # retry an agent that got no action for a second
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{n - finished[0]} agents did not finish")
                for i in range(n):
                    t = at[i]
                    if t >= 0 and t == seen[i]:
                        pubs[i].put(obs[t][i])
                    seen[i] = t
        finally:
            undeclare_all([sub, *pubs])
    out.put((got, time.process_time() - cpu))


def echo(router: str) -> None:
    """Answers each observation with action 0 at once (no model, no log): the bare bus."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with open_session(BusSettings(mode="client", connect=(router,))) as session:
        pubs: dict[str, zenoh.Publisher] = {}

        def answer(sample: zenoh.Sample) -> None:
            obs = protocol.decode_event(sample.payload.to_bytes())
            if isinstance(obs, ObsEvent):
                pub = pubs.get(obs.agent)
                if pub is None:
                    pub = pubs[obs.agent] = session.declare_publisher(
                        protocol.key(obs.agent, "action"),
                        congestion_control=zenoh.CongestionControl.BLOCK,
                    )
                pub.put(
                    protocol.encode_event(ActionEvent(run=obs.run, agent=obs.agent, t=obs.t, a=0))
                )

        sub = session.declare_subscriber("sct/*/obs", answer)
        token = session.liveliness().declare_token("sct/live/service/echo")
        stop.wait()
        undeclare_all([token, sub, *pubs.values()])


def commit_loop(db: str, steps: int) -> dict[str, Any]:
    """The step's two rows INSERTed and committed, ``steps`` times, on the log's server
    (one statement in autocommit: one round trip and one commit each)."""
    import psycopg

    with SqlLog.open(db) as log:
        log.append(
            [
                RunEvent(
                    run="r",
                    agent="a",
                    world="toy",
                    n_actions=3,
                    n_sensors=4,
                    histories=(1,),
                    seed=1,
                )
            ]
        )
        plain = db.replace("postgresql+psycopg://", "postgresql://", 1)
    sql = (  # an observation and its action, as the service's rows of a step
        f"INSERT INTO sct_events ({', '.join(COLUMNS)}) VALUES "
        "(%s, 1, 1, 1, %s, 0, 0, 0, 0, NULL), (%s, 1, 2, 1, %s, 1, 0, 0, 0, NULL)"
    )
    with psycopg.connect(plain, autocommit=True) as conn:
        sid = conn.execute("SELECT id FROM sct_streams").fetchone()
        assert sid is not None
        cpu, began = time.process_time(), time.perf_counter()
        for t in range(steps):
            conn.execute(sql, (sid[0], t, sid[0], t))
        seconds = time.perf_counter() - began
        cpu = time.process_time() - cpu
    return {
        "steps": steps,
        "steps_per_s": round(steps / seconds, 1),
        "client_cpu_us_per_step": round(cpu / steps * 1e6, 1),
    }


def figures(got: list[list[tuple[float, float]]], steps: int) -> dict[str, Any]:
    """Steady-state figures: the window from when the last agent is past its warm-up to when
    the first agent has finished, the steps that arrived within it."""
    opened = max(g[WARM_STEPS - 1][0] for g in got)
    closed = min(g[-1][0] for g in got)
    inside = [lat for g in got for (arrived, lat) in g if opened < arrived <= closed]
    lat = np.array(inside) * 1000
    return {
        "agents": len(got),
        "steps": steps,
        "window_s": round(closed - opened, 3),
        "window_agent_steps": len(inside),
        "agent_steps_per_s": round(len(inside) / (closed - opened), 1),
        "median_ms": round(float(np.median(lat)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
    }


def cpu_seconds(pid: int | None) -> float:
    """CPU time (user and system) a process has used so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pg_schema(url: str) -> tuple[str, str]:
    import psycopg

    schema = f"sct_bench_{uuid.uuid4().hex[:10]}"
    plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    sep = "&" if "?" in url else "?"
    return f"{url}{sep}options={quote(f'-csearch_path={schema}')}", schema


def drop_schema(url: str, schema: str) -> None:
    import psycopg

    plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'DROP SCHEMA "{schema}" CASCADE')


def one(db: str, shards: int, agents: int, steps: int, mode: str) -> dict[str, Any]:
    """The figures of one configuration (``mode`` "echo": the bare echo, no service)."""
    burst, pipeline = MODES.get(mode, (0, False))
    router = f"tcp/127.0.0.1:{free_port()}"
    bus = BusSettings(mode="router", listen=(router,))
    with open_session(bus) as session:
        procs = [
            SPAWN.Process(target=echo, args=(router,))
            if mode == "echo"
            else SPAWN.Process(target=shard, args=(db, router, f"s{k}", burst, pipeline))
            for k in range(shards)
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
            out = SPAWN.Queue()
            cpu = sum(cpu_seconds(p.pid) for p in procs)
            tag = f"b{uuid.uuid4().hex[:6]}"
            drv = SPAWN.Process(target=driver, args=(router, agents, steps, tag, out))
            drv.start()
            got: Any = None
            while got is None:
                try:
                    got = out.get(timeout=1.0)
                except queue.Empty:
                    if not drv.is_alive():
                        raise RuntimeError(
                            f"the driver failed (exit code {drv.exitcode})"
                        ) from None
            drv.join(30)
            cpu = sum(cpu_seconds(p.pid) for p in procs) - cpu
            timings, driver_cpu = got
            row = figures(timings, steps)
            done = agents * (steps + WARM_STEPS)
            row["service_cpu_us_per_step"] = round(cpu / done * 1e6, 1)
            row["driver_cpu_us_per_step"] = round(driver_cpu / done * 1e6, 1)
            return row
        finally:
            for p in procs:
                if p.pid is not None and p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
                p.join(30)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--steps-per-run", type=int, default=20000, help="agent-steps per figure")
    ap.add_argument("--max-steps", type=int, default=1000, help="steps of one agent at most")
    ap.add_argument("--repeat", type=int, default=1, help="runs per figure (the median)")
    ap.add_argument("--pg", default="postgresql+psycopg://postgres@127.0.0.1:5432/test")
    ap.add_argument("--no-pg", action="store_true")
    ap.add_argument("--no-sqlite", action="store_true")
    ap.add_argument("--shards", type=int, nargs="+", default=[1, 2], help="on PostgreSQL")
    ap.add_argument("--commit", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument(
        "--synchronous-commit-off",
        action="store_true",
        help="also PostgreSQL with synchronous_commit = off (pipelined only)",
    )
    ap.add_argument("--out", type=Path, default=Path("bench/results/fleet.json"))
    ap.add_argument(
        "--merge", action="store_true", help="keep the rows of --out this run does not redo"
    )
    ap.add_argument(
        "--limit",
        action="store_true",
        help="PostgreSQL, one agent: the bare echo and the bare commit loop in the same run, "
        "the limit 1/(1/echo + 1/commit loop) and the agent's ratio to it (nothing else)",
    )
    ap.add_argument("--limit-out", type=Path, default=Path("bench/results/fleet_limit.json"))
    args = ap.parse_args()
    if args.limit:
        return at_the_limit(args.pg, args.max_steps, args.repeat, args.commit, args.limit_out)
    backends = [b for b, off in (("sqlite", args.no_sqlite), ("postgresql", args.no_pg)) if not off]
    configs: list[tuple[str, int, str, bool]] = []
    for backend in backends:
        for shards in args.shards if backend == "postgresql" else [1]:
            configs += [(backend, shards, mode, False) for mode in args.commit]
            if backend == "postgresql" and args.synchronous_commit_off:
                configs.append((backend, shards, "pipelined", True))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for agents in args.agents:
            steps = max(20, min(args.max_steps, args.steps_per_run // agents))
            tries: dict[tuple[str, int, str, bool], list[dict[str, Any]]] = {}
            for _ in range(args.repeat):  # the configurations in turn, so that they share the
                for config in configs:  # machine's moods alike
                    backend, shards, mode, async_commit = config
                    n = steps if mode != "baseline" else max(20, steps // 4)
                    schema = None
                    if backend == "sqlite":
                        db = str(Path(tmp) / f"{uuid.uuid4().hex}.db")
                    else:
                        db, schema = pg_schema(args.pg)
                        if async_commit:
                            db += quote(" -csynchronous_commit=off")
                    try:
                        tries.setdefault(config, []).append(one(db, shards, agents, n, mode))
                    finally:
                        if schema is not None:
                            drop_schema(args.pg, schema)
            for config, got in tries.items():
                backend, shards, mode, async_commit = config
                row: dict[str, Any] = {"log": backend, "shards": shards, "commit": mode}
                if async_commit:
                    row["synchronous_commit"] = "off"
                got.sort(key=lambda r: float(r["agent_steps_per_s"]))
                row |= got[len(got) // 2]
                row["runs_agent_steps_per_s"] = [r["agent_steps_per_s"] for r in got]
                print(json.dumps(row), flush=True)
                rows.append(row)
    if args.merge and args.out.exists():
        redone = {_key(r) for r in rows}
        old = json.loads(args.out.read_text())["rows"]
        rows = [r for r in old if _key(r) not in redone] + rows
    rows.sort(key=_order)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "machine": platform.platform(),
                "cpus": os.cpu_count(),
                "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "command": "bench/bench_fleet.py " + " ".join(sys.argv[1:]),
                "rows": rows,
            },
            indent=1,
        )
        + "\n"
    )


def at_the_limit(pg: str, steps: int, repeat: int, modes: list[str], out: Path) -> None:
    """One agent on PostgreSQL against the echo and the commit loop of the same run."""
    tries: dict[str, list[float]] = {}
    rows: list[dict[str, Any]] = []
    for _ in range(repeat):
        for config in ["echo", "commit loop", *modes]:
            db, schema = pg_schema(pg)
            try:
                if config == "commit loop":
                    row = commit_loop(db, steps)
                    got = row["steps_per_s"]
                else:
                    row = one(db, 1, 1, steps, config)
                    got = row["agent_steps_per_s"]
            finally:
                drop_schema(pg, schema)
            tries.setdefault(config, []).append(float(got))
            rows.append({"config": config, **row})
            print(json.dumps(rows[-1]), flush=True)
        echo_s, commit_s = tries["echo"][-1], tries["commit loop"][-1]
        limit = 1 / (1 / echo_s + 1 / commit_s)
        rows.append(
            {
                "echo": echo_s,
                "commit_loop": commit_s,
                "limit_steps_per_s": round(limit, 1),
                "agent_over_limit": {m: round(tries[m][-1] / limit, 2) for m in modes},
                "load_average": os.getloadavg()[0],
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"command": "bench/bench_fleet.py " + " ".join(sys.argv[1:]), "rows": rows})
        + "\n"
    )


def _key(row: dict[str, Any]) -> tuple[Any, ...]:
    return (
        row["log"],
        row["shards"],
        row["commit"],
        row.get("synchronous_commit", "on"),
        row["agents"],
    )


def _order(row: dict[str, Any]) -> tuple[Any, ...]:
    log, shards, commit, sync, agents = _key(row)
    return (log != "sqlite", shards, sync, agents, list(MODES).index(commit))


if __name__ == "__main__":
    main()
