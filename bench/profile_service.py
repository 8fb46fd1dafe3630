"""Where a service's time goes per observation, without the bus: wall time per part.

    .venv/bin/python bench/profile_service.py [--db URL] [--agents 100] [--steps 300]

The service's own ``handle`` is called for every agent's observation in turn, one burst of all
agents per step, committed as the worker commits a burst (in the calling thread); publishing
goes nowhere.  Each part (decoding, the fold taking the observation, the decision, the
append with its commit, encoding the action) is timed by wrapping it, in wall-clock and in
the thread's CPU time (which the machine's load changes less; the commit's wait for a
server's disk is wall-clock only); "in all" is everything, the service's own bookkeeping
included.  The log is a temporary SQLite file (checkpointed as
``sct serve`` does) unless ``--db`` names one (a PostgreSQL URL with a fresh schema, say).
To compare with an older version, run this same file with that version first on
``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import sct_model.fold as fold_module
from sct_model.events import ObsEvent, RunEvent
from sensorimotor.services import daemon, protocol
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog

CHECKPOINT_PAGES = getattr(daemon, "CHECKPOINT_PAGES", 1000)


class _Nowhere:
    def put(self, payload: bytes) -> None:
        pass


class _Session:
    def declare_publisher(self, *args: Any, **kwargs: Any) -> _Nowhere:
        return _Nowhere()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default=None)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db = args.db or str(Path(tmp) / "profile.db")
        with SqlLog.open(db) as log:
            if hasattr(log, "checkpoint_every"):  # as `sct serve` does (an older one: not)
                log.checkpoint_every(CHECKPOINT_PAGES)
            run(log, args.agents, args.steps)


def run(log: SqlLog, n: int, steps: int) -> None:
    spent: dict[str, list[float]] = {}

    def timed(owner: Any, name: str, label: str) -> None:
        inner: Callable[..., Any] = getattr(owner, name)

        def wrapper(*a: Any, **k: Any) -> Any:
            start, cpu = time.perf_counter(), time.thread_time()
            try:
                return inner(*a, **k)
            finally:
                both = spent.setdefault(label, [0.0, 0.0])
                both[0] += time.perf_counter() - start
                both[1] += time.thread_time() - cpu

        setattr(owner, name, wrapper)

    # the worker's own commit (an older version, which has no log thread, has no such setting)
    kwargs = {"pipeline": False} if "pipeline" in inspect.signature(SMCService).parameters else {}
    svc = SMCService(_Session(), log, service_id="profile", **kwargs)  # type: ignore[arg-type]
    agents = [f"a{i}" for i in range(n)]
    rid = f"p-{uuid.uuid4().hex[:8]}"  # a run of its own: a log of an earlier profile goes on
    for i, a in enumerate(agents):
        run_event = RunEvent(
            run=rid, agent=a, world="toy", n_actions=3, n_sensors=4, histories=(1, 2, 3), seed=i
        )
        svc.handle(protocol.key(a, "run"), protocol.encode_event(run_event))
    payloads = [
        [
            protocol.encode_event(ObsEvent(run=rid, agent=a, t=t, s=(t + i) % 4))
            for i, a in enumerate(agents)
        ]
        for t in range(steps)
    ]
    keys = [protocol.key(a, "obs") for a in agents]

    def step(t: int) -> None:
        svc._worker.in_burst = n > 1  # one agent: each message its own burst, as in a loop
        for key, payload in zip(keys, payloads[t], strict=True):
            svc.handle(key, payload)
        svc._worker.in_burst = False
        svc.committer.commit()

    step(0)
    timed(protocol, "decode_event", "decode the observation")
    timed(fold_module.Fold, "apply", "the fold takes it")
    timed(fold_module.Fold, "act", "decide (and fold the action)")
    timed(log, "append", "append and commit")
    timed(protocol, "encode_event", "encode the action")
    start, cpu = time.perf_counter(), time.thread_time()
    for t in range(1, steps):
        step(t)
    seconds, cpu = time.perf_counter() - start, time.thread_time() - cpu
    done = n * (steps - 1)
    print(
        f"{log.dialect}, {n} agents: {done / seconds:,.0f} observations/s, "
        f"{seconds / done * 1e6:.1f} µs each in all ({cpu / done * 1e6:.1f} µs of CPU)"
    )
    print(f"  {'part':32s} {'wall':>8s} {'CPU':>8s}")
    for label, (wall, used) in spent.items():
        print(f"  {label:32s} {wall / done * 1e6:6.1f} µs {used / done * 1e6:6.1f} µs")


if __name__ == "__main__":
    main()
