"""What ``sct serve`` takes to start on a log of many ended runs: the lazy start
(services/start.py, the running runs folded in one pass) against folding the whole log (what
a start of more than 8 agents did before, and what ``--strict`` does).

    .venv/bin/python bench/bench_lazy_start.py [--runs 20000] [--agents 50] \\
        [--out bench/results/lazy_start.json]

One process, the SQLite log in a temporary folder, written once (the runs of
tests/services/test_lazy_start.py: each stepped once and ended but the last run of agent a0);
each figure is the best of 3, CPU seconds of this process (its threads' and SQLite's
included), with the wall clock beside it.  Both starts must keep the same running run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sensorimotor.services.start import start  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from sensorimotor.store.replay import replay  # noqa: E402
from tests.services.test_lazy_start import runs_of  # noqa: E402


def best_of(n: int, work: Callable[[], Any]) -> tuple[float, float, Any]:
    """(CPU s, wall s, result) of the fastest (by CPU) of ``n`` calls of ``work``."""
    best: tuple[float, float, Any] | None = None
    for _ in range(n):
        cpu, wall = time.process_time(), time.perf_counter()
        out = work()
        took = (time.process_time() - cpu, time.perf_counter() - wall, out)
        if best is None or took[0] < best[0]:
            best = took
    assert best is not None
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20_000)
    parser.add_argument("--agents", type=int, default=50)
    parser.add_argument("--out", default="bench/results/lazy_start.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / "log.db")
        with SqlLog.open(path) as log:
            events = runs_of(args.runs, args.agents)
            for i in range(0, len(events), 8192):
                log.append(events[i : i + 8192])
        with SqlLog.open(path, create=False) as log:
            lazy_cpu, lazy_wall, lazy = best_of(3, lambda: start(log))
            full_cpu, full_wall, full = best_of(3, lambda: replay(log, progress=False))
            going = [key for key, st in full.fold.agents.items() if not st.ended]
            assert list(lazy.result.fold.agents) == [k for k in going if k[0] != "r000001"]
            events_n = log.last_seq()
    result = {
        "runs": args.runs,
        "agents": args.agents,
        "events": events_n,
        "lazy_start": {"cpu_s": round(lazy_cpu, 3), "wall_s": round(lazy_wall, 3)},
        "full_fold": {"cpu_s": round(full_cpu, 3), "wall_s": round(full_wall, 3)},
        "full_over_lazy_cpu": round(full_cpu / lazy_cpu, 1),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
