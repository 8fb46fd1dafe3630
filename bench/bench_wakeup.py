"""What waiting between steps costs the next step: the service's handling of an observation,
back to back and with a pause before each, the pause slept, napped or spun.

    .venv/bin/python bench/bench_wakeup.py [--steps 3000] [--out bench/results/wakeup.json]

One process, one zenoh session without endpoints, the SQLite log in a temporary folder;
``SMCService.handle`` is called directly (the service not started: each observation is stored
at once, and its action published on that session, where no one receives it).  The figures are
the median wall and CPU time of one handling; every observation must be logged and answered.
On a VM whose idle vCPU halts, a slept pause makes the next handling slower; a yielding busy
wait (what the service's worker and the adapter's link do between messages) keeps it close to
back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sct_model.events import ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog

PAUSE_S = 0.0005


def pause_kinds() -> dict[str, Callable[[], None] | None]:
    lock = threading.Lock()
    lock.acquire()

    def spin(step: Callable[[], Any]) -> Callable[[], None]:
        def wait() -> None:
            end = time.perf_counter() + PAUSE_S
            while time.perf_counter() < end:
                step()

        return wait

    return {
        "back to back": None,
        "sleep 0.5 ms": lambda: time.sleep(PAUSE_S),
        "naps of 50 us for 0.5 ms": spin(lambda: time.sleep(0.00005)),
        "lock waits of 50 us for 0.5 ms": spin(lambda: lock.acquire(timeout=0.00005)),
        "yielding busy wait of 0.5 ms": spin(os.sched_yield),
    }


def measure(pause: Callable[[], None] | None, steps: int) -> dict[str, float]:
    with (
        tempfile.TemporaryDirectory() as folder,
        SqlLog.open(str(Path(folder) / "log.db")) as log,
        open_session(BusSettings()) as session,
    ):
        service = SMCService(session, log)  # not started: handle() is called directly
        run = RunEvent(
            run="r", agent="bench", world="trivial", n_actions=4, n_sensors=5,
            histories=(1, 2, 3), seed=1,
        )  # fmt: skip
        service.handle(protocol.key("bench", "run"), protocol.encode_event(run))
        key = protocol.key("bench", "obs")
        payloads = [
            protocol.encode_event(ObsEvent(run="r", agent="bench", t=t, s=(t * 7) % 5))
            for t in range(steps)
        ]
        wall: list[float] = []
        cpu: list[float] = []
        for payload in payloads:
            if pause is not None:
                pause()
            t0, c0 = time.perf_counter(), time.thread_time()
            service.handle(key, payload)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        if service.stats.actions != steps or service.stats.logged != 1 + 2 * steps:
            raise SystemExit(f"not every observation was logged and answered: {service.stats}")
    return {
        "median_us": statistics.median(wall) * 1e6,
        "median_cpu_us": statistics.median(cpu) * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--out", type=Path, default=Path("bench/results/wakeup.json"))
    args = parser.parse_args()
    results = {name: measure(pause, args.steps) for name, pause in pause_kinds().items()}
    base = results["back to back"]["median_us"]
    for entry in results.values():
        entry["over_back_to_back"] = entry["median_us"] / base
    text = json.dumps(
        {
            "benchmark": "one service step after a pause",
            "python": platform.python_version(),
            "steps": args.steps,
            "handling": results,
        },
        indent=2,
    )
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
