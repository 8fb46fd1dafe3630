"""A flood of garbage agent keys against one PostgreSQL shard, from a separate process over TCP.

    .venv/bin/python bench/bench_flood.py [--keys 100000] [--bound 40] \
        [--out bench/results/flood.json]

Issue 24, item 3: a shard claims an agent (a PostgreSQL advisory lock) only for a message that
decodes and is admitted, lets go of those it only looked at, and holds at most
``max_live_agents``.  This starts a shard (in this process, on a fresh schema of the
PostgreSQL at ``$SCT_TEST_PG``) listening on a loopback port, a real robot stepping on the
shard's own session, and a child process that connects over TCP and puts ``--keys`` messages,
each on a key of its own (tests/fleet/test_flood.py's mix: mostly bytes that decode to
nothing, valid runs, observations of agents with no run, text no store can hold).  It reports
how long the shard took to handle the flood, the most advisory locks its session held at any
sample (every 0.2 s, from ``pg_locks``), whether it stayed up, and the robot's steps and
slowest step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import quote

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model import Fold  # noqa: E402
from sensorimotor.services.bridge import BridgeReport, run_world  # noqa: E402
from sensorimotor.services.bus import BusSettings, open_session  # noqa: E402
from sensorimotor.services.limits import DEFAULT_LIMITS  # noqa: E402
from sensorimotor.services.link import AgentLink  # noqa: E402
from sensorimotor.services.ownership import AdvisoryLocks  # noqa: E402
from sensorimotor.services.service import SMCService  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from tests.fleet.test_flood import garbage, held_locks  # noqa: E402
from tests.ports import free_port  # noqa: E402
from tests.services.toy import ToyWorld  # noqa: E402
from tests.store.conftest import PG_URL, pg_unavailable  # noqa: E402

SID = f"flood-{uuid.uuid4().hex[:8]}"
"""The shard's id: the lock table is the server's, so its locks are counted by it."""


def flood(endpoint: str, keys: int) -> None:
    """(The child.) Put ``keys`` garbage messages on the shard's endpoint, then wait until
    the parent says it has them all (closing the session early would drop queued ones)."""
    with open_session(BusSettings(connect=(endpoint,))) as session:
        time.sleep(1.0)  # the connection is up before the first put
        rng = random.Random(24)
        t0 = time.perf_counter()
        for i in range(keys):
            session.put(*garbage(i, rng))
        print(json.dumps({"put_seconds": round(time.perf_counter() - t0, 2)}), flush=True)
        sys.stdin.read()  # until the parent closes it


def main(keys: int, bound: int, steps: int) -> dict[str, Any]:
    why = pg_unavailable()
    if why:
        raise SystemExit(f"bench_flood: {why}")
    import psycopg

    plain = PG_URL.replace("postgresql+psycopg://", "postgresql://", 1)
    schema = f"sct_bench_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    url = f"{PG_URL}{'&' if '?' in PG_URL else '?'}options={quote(f'-csearch_path={schema}')}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out: dict[str, Any] = {"keys": keys, "bound": bound, "python": platform.python_version()}
    try:
        limits = replace(DEFAULT_LIMITS, max_live_agents=bound)
        with (
            open_session(BusSettings(listen=(endpoint,))) as session,
            SqlLog.open(url) as log,
            SqlLog.open(url) as reader,
        ):
            svc = SMCService(
                session,
                log,
                Fold(),
                service_id=SID,
                limits=limits,
                ownership=AdvisoryLocks(log, SID),
            ).start()
            try:
                out.update(_run(svc, session, reader, endpoint, keys, steps))
            finally:
                svc.stop()
    finally:
        with psycopg.connect(plain, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{schema}" CASCADE')
    return out


def _run(
    svc: SMCService, session: Any, reader: SqlLog, endpoint: str, keys: int, steps: int
) -> dict[str, Any]:
    reports: list[BridgeReport] = []
    worst = [0.0]
    half = threading.Event()

    def robot() -> None:
        with AgentLink(session, "real", spin_s=0, give_up_after=120) as link:
            last = [time.perf_counter()]

            def on_step(t: int, _info: object) -> None:
                now = time.perf_counter()
                worst[0] = max(worst[0], now - last[0])
                last[0] = now
                if t == 20:
                    half.set()

            reports.append(run_world(ToyWorld(), link, steps=steps, seed=9, on_step=on_step))

    stepping = threading.Thread(target=robot)
    stepping.start()
    if not half.wait(60):
        raise SystemExit("bench_flood: the robot did not step")
    peak = [0]
    sampling = threading.Event()

    def sample() -> None:
        while not sampling.wait(0.2):
            peak[0] = max(peak[0], held_locks(reader, SID))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    before = svc.stats.received
    t0 = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, __file__, "--flood-child", endpoint, "--keys", str(keys)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert child.stdout is not None and child.stdin is not None
    put = json.loads(child.stdout.readline() or "{}")
    deadline = time.monotonic() + 600
    while svc.stats.received < before + keys and time.monotonic() < deadline:
        if svc.failed is not None:
            break
        time.sleep(0.05)
    svc.wait_idle(120)
    handled = time.perf_counter() - t0
    child.stdin.close()
    child.wait(60)
    sampling.set()
    sampler.join()
    stepping.join(300)
    state = svc.state()
    rejected = {k: v["count"] for k, v in state["rejected"].items()}
    report = reports[0] if reports else None
    return {
        "received": svc.stats.received - before,
        "handled_seconds": round(handled, 2),
        "messages_per_second": round((svc.stats.received - before) / handled),
        **put,
        "failed": None if svc.failed is None else str(svc.failed),
        "peak_locks": peak[0],
        "locks_after": held_locks(reader, SID),
        "rejected": rejected,
        "robot_steps": None if report is None else report.steps,
        "robot_ended": None if report is None else report.ended,
        "robot_worst_step_s": round(worst[0], 3),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keys", type=int, default=100_000)
    parser.add_argument("--bound", type=int, default=40)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--flood-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.flood_child:
        flood(args.flood_child, args.keys)
        raise SystemExit(0)
    result = main(args.keys, args.bound, args.steps)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    os._exit(0)
