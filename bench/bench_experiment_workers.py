"""Benchmark of ``sct experiment NAME --workers N`` (and ``--ray local``) against a serial run.

    .venv/bin/python bench/bench_experiment_workers.py [--experiment fig5] [--workers 2]
        [--ray] [--tries 1] [--merge] [--out bench/results/experiment_workers.json]
        [-- SETTINGS...]

Runs the experiment as a fresh ``sct`` process serially, then with ``--workers N`` (then, with
``--ray``, on a local Ray instance), each into the same ``--out`` folder in turn (moved aside
after), with the settings given after ``--`` (default: the full size); ``--tries K`` times,
the ways taking turns, the best wall clock of each kept (all tries listed). Per run: wall clock, CPU
time of the process and of every process it waited for (its workers; Ray's own processes are
not counted), the load average before and after; the speed-up is the serial wall clock over
each run's, in the same run of this script; and whether the JSON (its ``seconds`` blanked) and
the figures are byte-identical to the serial run's. Writes JSON to stdout and to ``--out``.

``--merge`` also times, in this process, what the process that starts the workers does per run:
one run of the experiment at its full size (its first seed) by one worker, its events then
appended to a fresh SQLite log through the write discipline (the time spent appending, CPU
and wall clock): the part of a run that does not spread over workers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SCT = str(Path(sys.executable).with_name("sct"))


def run(argv: list[str]) -> dict[str, Any]:
    """One ``sct`` process: wall clock, CPU time (it and its waited-for children), load."""
    load = os.getloadavg()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "command": " ".join(argv[1:]),
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "load_before": [round(x, 2) for x in load],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def merge_cost(name: str) -> dict[str, Any]:
    """One run by one worker; the seconds its events take to reach a fresh log."""
    sys.path.insert(0, str(ROOT))
    import dataclasses

    from sensorimotor.experiments import experiment
    from sensorimotor.experiments.common import EventLog
    from sensorimotor.experiments.parallel import Workers
    from sensorimotor.store.discipline import FoldWriter
    from sensorimotor.store.log import SqlLog

    exp = experiment(name)
    settings = exp.settings()
    settings = dataclasses.replace(settings, seeds=settings.seeds[:1])
    spent = {"wall_s": 0.0, "cpu_s": 0.0}
    with tempfile.TemporaryDirectory() as tmp, SqlLog.open(str(Path(tmp) / "m.db")) as log:
        append = FoldWriter(log).append

        def timed_append(batch: Any) -> None:
            w, c = time.perf_counter(), time.process_time()
            append(batch)
            spent["wall_s"] += time.perf_counter() - w
            spent["cpu_s"] += time.process_time() - c

        events = EventLog(timed_append)
        with Workers(workers=1) as one:
            exp.run(settings, events, lambda _n: None, one)
        events.flush()
        return {
            "events": events.count,
            **{k: round(v, 2) for k, v in spent.items()},
            "events_per_s": round(events.count / spent["wall_s"]),
        }


def blanked(path: Path) -> bytes:
    return re.sub(rb'\n "seconds": [0-9.]+,\n', b'\n "seconds": null,\n', path.read_bytes())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="fig5")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ray", action="store_true", help="also a run on a local Ray instance")
    parser.add_argument("--merge", action="store_true", help="only time one run's merge")
    parser.add_argument("--tries", type=int, default=1, help="runs of each way, taking turns")
    parser.add_argument("--out", default=str(ROOT / "bench/results/experiment_workers.json"))
    parser.add_argument("settings", nargs="*", help="settings flags (after --)")
    args = parser.parse_args()
    name = args.experiment
    if args.merge:
        print(json.dumps({"experiment": name, "merge_one_run": merge_cost(name)}, indent=1))
        return 0
    ways = {"serial": [], f"workers{args.workers}": ["--workers", str(args.workers)]}
    if args.ray:
        ways["ray-local"] = ["--ray", "local"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        rows: dict[str, Any] = {}
        tries: dict[str, list[dict[str, Any]]] = {way: [] for way in ways}
        for _ in range(args.tries):  # the ways take turns; the best wall clock of each is kept
            for way, flags in ways.items():
                argv = [SCT, "experiment", name, *args.settings, *flags, "--out", str(out)]
                tries[way].append(run(argv))
                shutil.rmtree(Path(tmp) / way, ignore_errors=True)
                out.rename(Path(tmp) / way)
        for way, done in tries.items():
            rows[way] = {**min(done, key=lambda r: r["wall_s"]), "tries": done}
        serial = Path(tmp) / "serial"
        for way, row in rows.items():
            here = Path(tmp) / way
            row["speedup"] = round(rows["serial"]["wall_s"] / row["wall_s"], 3)
            row["json_identical"] = blanked(here / f"{name}.json") == blanked(
                serial / f"{name}.json"
            )
            pngs = sorted(p.name for p in serial.glob("*.png"))
            row["figures_identical"] = all(
                (here / p).read_bytes() == (serial / p).read_bytes() for p in pngs
            )
            row["figures"] = len(pngs)
        shutil.rmtree(tmp, ignore_errors=True)
    report = {
        "experiment": name,
        "settings": args.settings or "full size",
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "runs": rows,
    }
    text = json.dumps(report, indent=1)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
