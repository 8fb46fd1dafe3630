"""Benchmark of the closed loop: a trivial world <-> zenoh <-> service (durable append) <-> zenoh.

    .venv/bin/python bench/bench_service.py [--steps 20000] [--rounds 3] [--no-blocking]
        [--out bench/results/service.json]

The service (``sct serve`` code, SQLite log in a temporary folder, synchronous=NORMAL) and the
adapter run as two processes (spawn) over TCP loopback.  The adapter times each step from
publishing s(t) to receiving a(t).  As a baseline in the same run, the same adapter talks to
an echo process that answers each observation with an action at once (no model, no log): the
ratio says what the service adds to the bare zenoh round trip.  A third run has the service
and the adapter block on each message instead of polling for it (``spin_s`` = 0 on both sides),
which shows what polling buys on this machine.  ``--rounds`` runs the echo and the service
in turn that many times (the ratio of each round is of two runs a few seconds apart: on a
loaded machine the load moves between them), and each run reports the CPU time of its server
process per step (from /proc, over the timed steps only), which the load does not change much.
Each round also times, alone in this process, the step's durable commit and the model
(:func:`floor`): the echo's step plus those two is the best any service could do here.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import platform
import signal
import socket
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session, undeclare_all
from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.daemon import main as serve
from sensorimotor.services.link import SPIN_S as LINK_SPIN_S
from sensorimotor.services.link import AgentLink


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def run_service(db: str, endpoint: str, spin_s: float | None = None) -> None:
    settings = ServeSettings(db=db, bus=BusSettings(listen=(endpoint,)), snapshot_every=0)
    if spin_s is not None:
        settings = replace(settings, spin_s=spin_s)
    serve(settings)


def run_echo(endpoint: str) -> None:
    """Answers every observation with action 0 at once: the bare round trip."""
    stop = False

    def handler(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, handler)
    with open_session(BusSettings(listen=(endpoint,))) as session:
        pub = session.declare_publisher(
            protocol.key("bench", "action"), congestion_control=zenoh.CongestionControl.BLOCK
        )

        def answer(sample: zenoh.Sample) -> None:
            obs = protocol.decode_event(sample.payload.to_bytes())
            if isinstance(obs, ObsEvent):
                pub.put(
                    protocol.encode_event(ActionEvent(run=obs.run, agent=obs.agent, t=obs.t, a=0))
                )

        sub = session.declare_subscriber(protocol.key("bench", "obs"), answer)
        while not stop:
            time.sleep(0.05)
        undeclare_all([sub, pub])


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def trivial_run(run: str) -> RunEvent:
    """The run of :func:`drive`'s world: 4 actions, 5 readings, history lengths 1-3."""
    return RunEvent(
        run=run,
        agent="bench",
        world="trivial",
        n_actions=4,
        n_sensors=5,
        histories=(1, 2, 3),
        seed=1,
    )


def drive(endpoint: str, steps: int, out: Any, spin_s: float | None = None) -> None:
    """The adapter: a trivial world (s(t+1) = (s(t) + a(t)) mod 5), timed per step."""
    with (
        open_session(BusSettings(connect=(endpoint,))) as session,
        AgentLink(
            session, "bench", timeout=5.0, spin_s=LINK_SPIN_S if spin_s is None else spin_s
        ) as link,
    ):
        link.wait_for_service(20)
        run = f"bench-{os.getpid()}"
        link.start(trivial_run(run))
        times = np.empty(steps, dtype=np.int64)
        s = 0
        clock = time.perf_counter_ns
        out.put("go")
        t0 = time.perf_counter()
        for t in range(steps):
            start = clock()
            action = link.observe(ObsEvent(run=run, agent="bench", t=t, s=s))
            times[t] = clock() - start
            s = (s + action.a + (t % 3 == 0)) % 5
            if s == 3 and action.a == 2:
                link.reward(t, 1)
        seconds = time.perf_counter() - t0
        out.put("done")
    us = times / 1000.0
    out.put(
        {
            "steps": steps,
            "steps_per_s": steps / seconds,
            "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)),
        }
    )


def floor(folder: str, steps: int) -> dict[str, float]:
    """The two parts of a step that the service cannot leave out and the echo does not have,
    timed alone in this process: the durable commit of the step's two rows (the service's own
    guarded INSERT, a bare sqlite3 loop on a fresh log of the same layout in the same folder,
    WAL and synchronous=NORMAL as ``sct serve``) and the model (``sct_model``'s fold of the
    observation, the decision and the fold of the action, the same world as :func:`drive`).
    A service that spent nothing else would take the echo's step plus these two."""
    import sqlite3

    from sct_model.events import RewardEvent
    from sct_model.fold import Fold
    from sensorimotor.store.log import SqlLog, _insert_if_at
    from sensorimotor.store.sqltext import STATEMENTS

    db = str(Path(tempfile.mkdtemp(dir=folder)) / "floor.db")
    with SqlLog.open(db):
        pass  # the layout, made by the log itself
    with contextlib.closing(sqlite3.connect(db, isolation_level=None)) as con:
        con.execute("PRAGMA journal_mode = WAL")
        con.execute("PRAGMA synchronous = NORMAL")
        con.execute("INSERT INTO sct_streams (run, agent) VALUES ('floor', 'bench')")
        insert = _insert_if_at(STATEMENTS["sqlite"].insert_event, 2)
        head, start = 0, time.perf_counter()
        for t in range(steps):
            obs = [1, 1, 0, 1, t, t % 5, 0, 0, 1_700_000_000_000 + t, None]
            action = [1, 1, 1, 1, t, t % 4, 0, 0, 1_700_000_000_000 + t, None]
            head = con.execute(insert, [*obs, *action, 1, head]).lastrowid or 0
        commit_us = (time.perf_counter() - start) / steps * 1e6
    fold = Fold()
    fold.apply(trivial_run("floor"))
    s, start = 0, time.perf_counter()
    for t in range(steps):
        fold.apply(ObsEvent(run="floor", agent="bench", t=t, s=s))
        a = fold.act("floor", "bench").a
        s = (s + a + (t % 3 == 0)) % 5
        if s == 3 and a == 2:
            fold.apply(RewardEvent(run="floor", agent="bench", t=t, value=1))
    model_us = (time.perf_counter() - start) / steps * 1e6
    return {"commit_us": commit_us, "model_us": model_us}


def measure(
    target: Any, args: tuple[Any, ...], endpoint: str, steps: int, spin_s: float | None = None
) -> dict[str, Any]:
    ctx = mp.get_context("spawn")  # a forked child that opens a zenoh session hangs
    server = ctx.Process(target=target, args=args)
    server.start()
    queue = ctx.Queue()
    client = ctx.Process(target=drive, args=(endpoint, steps, queue, spin_s))
    try:
        client.start()
        assert queue.get(timeout=600) == "go"
        cpu0 = cpu_seconds(server.pid or 0)
        assert queue.get(timeout=600) == "done"
        cpu = cpu_seconds(server.pid or 0) - cpu0
        result: dict[str, Any] = queue.get(timeout=600)
        result["server_cpu_us_per_step"] = cpu / steps * 1e6
        client.join(60)
    finally:
        if client.is_alive():
            client.kill()
        if server.pid is not None and server.is_alive():
            os.kill(server.pid, signal.SIGTERM)
        server.join(60)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--no-blocking", action="store_true", help="leave out polling off")
    parser.add_argument("--out", type=Path, default=Path("bench/results/service.json"))
    args = parser.parse_args()
    rounds: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as folder:
        for i in range(args.rounds):
            echo_ep = free_endpoint()
            echo = measure(run_echo, (echo_ep,), echo_ep, args.steps)
            svc_ep = free_endpoint()
            db = str(Path(folder) / f"log{i}.db")
            service = measure(run_service, (db, svc_ep), svc_ep, args.steps)
            one: dict[str, Any] = {
                "echo_baseline": echo,
                "service": service,
                "service_over_echo_steps": service["steps_per_s"] / echo["steps_per_s"],
                "service_over_echo_latency": service["median_us"] / echo["median_us"],
                "load_average": os.getloadavg()[0],
            }
            if not args.no_blocking:
                block_ep = free_endpoint()
                db = str(Path(folder) / f"blocking{i}.db")
                blocking = measure(run_service, (db, block_ep, 0.0), block_ep, args.steps, 0.0)
                one["service_without_polling"] = blocking
                one["polling_speedup"] = service["steps_per_s"] / blocking["steps_per_s"]
            parts = floor(folder, args.steps)
            echo_us = 1e6 / echo["steps_per_s"]
            one["floor"] = {
                **parts,
                "echo_us_per_step": echo_us,
                "best_service_over_echo": echo_us
                / (echo_us + parts["commit_us"] + parts["model_us"]),
            }
            rounds.append(one)
            print(
                f"round {i + 1}: echo {echo['steps_per_s']:,.0f} steps/s, service "
                f"{service['steps_per_s']:,.0f} ({one['service_over_echo_steps']:.2f}x), "
                f"service CPU {service['server_cpu_us_per_step']:.0f} µs/step, echo CPU "
                f"{echo['server_cpu_us_per_step']:.0f} µs/step, load {one['load_average']:.1f}; "
                f"floor: commit {parts['commit_us']:.0f} µs, model {parts['model_us']:.0f} µs, "
                f"at best {one['floor']['best_service_over_echo']:.2f}x",
                flush=True,
            )
    ratios = sorted(r["service_over_echo_steps"] for r in rounds)
    result = {
        "benchmark": "service closed loop, two processes, TCP loopback",
        "python": platform.python_version(),
        "zenoh": zenoh.__version__ if hasattr(zenoh, "__version__") else "?",
        "steps": args.steps,
        "service_over_echo_steps_median": ratios[len(ratios) // 2],
        "rounds": rounds,
    }
    text = json.dumps(result, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
