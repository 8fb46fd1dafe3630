"""Benchmark of ``sct log export``: JSON Lines and MCAP (with and without the derived channels)
of a log of the simulated pusher, and ``sct render``'s drawing.

    .venv/bin/python bench/bench_export.py [--steps 20000]

Records ``--steps`` steps of the pusher (the experiments' logged agent: every event appended
to an SQLite log), then times a plain read of the log's events (``read_slice``: every row made
an event, what a tool reads the log as; a gauge of the machine's load), a read of its rows
alone (``read_pages``: the floor under an export that needs no events), and each export of the
whole log as ``sct log export`` writes it, once each (wall clock and CPU time), and the same
exports through events (``through_events``: ``write_jsonl``/``write_mcap`` of ``read_slice``,
what ``sct log export`` ran before it read rows); then, in the
same run, the exports as they were before the chunked MCAP writer (bench/export_baseline.py)
and as they are now, taking turns twice (``before_and_now``: the faster of each, and the
speedup). With ``--before DIR`` (a source tree of an earlier sct, e.g. ``git archive 3e94b0a |
tar -x -C DIR``), the same run also times ``sct log export``'s writers of that tree and of this
one on the same log, each in a process of its own, taking turns twice (``against_before``:
events per second and per CPU second, the best of each). Writes JSON to stdout and to
bench/results/export.json (``--out``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent.parent
ROOT = Path(os.environ.get("SCT_BENCH_TREE") or HERE)
"""The source tree whose exporters are timed (``--before``'s child processes name another)."""
sys.path.insert(0, str(ROOT))

from bench.export_baseline import write_jsonl_before, write_mcap_before  # noqa: E402
from sensorimotor.adapters.sim import PusherWorld  # noqa: E402
from sensorimotor.adapters.sim.draw import Caption, draw_world  # noqa: E402
from sensorimotor.experiments.common import EventLog  # noqa: E402
from sensorimotor.experiments.pusher import logged_pusher  # noqa: E402
from sensorimotor.experiments.training import train_pusher  # noqa: E402
from sensorimotor.store.jsonl import export_jsonl, write_jsonl  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from sensorimotor.store.logslice import read_pages, read_slice  # noqa: E402
from sensorimotor.store.mcap import write_mcap, write_mcap_pages  # noqa: E402


def record(db: str, steps: int) -> int:
    with SqlLog.open(db) as log:
        events = EventLog(sink=log.append)
        world = PusherWorld()
        agent = logged_pusher(events, world, run="bench", seed=0, histories=(1, 2, 3))
        train_pusher(steps, 0, world=world, agent=agent)
        agent.end()
        return log.last_seq()


def timed_mcap(log: SqlLog, derived: bool) -> dict[str, Any]:
    """``sct log export --format mcap``'s writer (pages of rows, events made only for the
    fold of the derived channels)."""
    out = io.BytesIO()
    t0, c0 = time.perf_counter(), time.process_time()
    report = write_mcap_pages(read_pages(log), out, derived=derived)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu, 3),
        "events_per_s": round(report.events / seconds),
        "events_per_cpu_s": round(report.events / cpu),
        "derived_messages": report.derived,
        "bytes": len(out.getvalue()),
    }


def timed_cpu(fn: Any, events: int) -> dict[str, Any]:
    """Wall clock and CPU time of ``fn()``, and events/s of each."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu, 3),
        "events_per_s": round(events / seconds),
        "events_per_cpu_s": round(events / cpu),
    }


def timed(fn: Any) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def compare(log: SqlLog, events: int) -> dict[str, Any]:
    """The exports before (bench/export_baseline.py) and now, taking turns twice in this run:
    events/s of each, and now / before."""
    runs: dict[str, list[float]] = {}
    cases = {
        "jsonl": (
            lambda: write_jsonl_before(read_slice(log), io.StringIO()),
            lambda: export_jsonl(log, io.StringIO()),
        ),
        "mcap": (
            lambda: write_mcap_before(read_slice(log), io.BytesIO()),
            lambda: write_mcap_pages(read_pages(log), io.BytesIO()),
        ),
        "mcap_no_derived": (
            lambda: write_mcap_before(read_slice(log), io.BytesIO(), derived=False),
            lambda: write_mcap_pages(read_pages(log), io.BytesIO(), derived=False),
        ),
    }
    for _ in range(2):
        for name, (before, now) in cases.items():
            runs.setdefault(f"{name}_before", []).append(timed(before))
            runs.setdefault(f"{name}_now", []).append(timed(now))
    out: dict[str, Any] = {}
    for name in cases:
        before = min(runs[f"{name}_before"])
        now = min(runs[f"{name}_now"])
        out[name] = {
            "before_events_per_s": round(events / before),
            "now_events_per_s": round(events / now),
            "speedup": round(before / now, 2),
        }
    return out


def exporters(db: str) -> dict[str, Any]:
    """CPU and wall clock of ``sct log export``'s writers of :data:`ROOT` on the log ``db``."""
    with SqlLog.open(db, create=False) as log:
        events = log.last_seq()
        return {
            "tree": str(ROOT),
            "jsonl": timed_cpu(lambda: export_jsonl(log, io.StringIO()), events),
            "mcap": timed_cpu(lambda: write_mcap_pages(read_pages(log), io.BytesIO()), events),
            "mcap_no_derived": timed_cpu(
                lambda: write_mcap_pages(read_pages(log), io.BytesIO(), derived=False), events
            ),
        }


def against(before: Path, db: str) -> dict[str, Any]:
    """:func:`exporters` of the tree ``before`` and of this one, each run in a child process,
    taking turns twice; the best of each and now / before (per CPU second and wall clock)."""
    runs: dict[str, list[dict[str, Any]]] = {"before": [], "now": []}
    for _ in range(2):
        for name, tree in (("before", before), ("now", HERE)):
            env = {**os.environ, "SCT_BENCH_TREE": str(tree), "PYTHONPATH": str(tree)}
            child = subprocess.run(
                [sys.executable, str(Path(__file__).resolve()), "--time-exporters", db],
                env=env,
                cwd=tree,
                check=True,
                capture_output=True,
                text=True,
            )
            runs[name].append(json.loads(child.stdout))
    out: dict[str, Any] = {"before_tree": str(before)}
    for case in ("jsonl", "mcap", "mcap_no_derived"):
        best = {
            name: {
                "events_per_s": max(r[case]["events_per_s"] for r in results),
                "events_per_cpu_s": max(r[case]["events_per_cpu_s"] for r in results),
            }
            for name, results in runs.items()
        }
        out[case] = {
            **best,
            "now_over_before_cpu": round(
                best["now"]["events_per_cpu_s"] / best["before"]["events_per_cpu_s"], 2
            ),
            "now_over_before_wall": round(
                best["now"]["events_per_s"] / best["before"]["events_per_s"], 2
            ),
        }
    return out


def main(steps: int, baseline: bool = True, before: Path | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        db = str(Path(tmp) / "bench.db")
        events = record(db, steps)
        with SqlLog.open(db, create=False) as log:
            t0, c0 = time.perf_counter(), time.process_time()
            read = sum(1 for _ in read_slice(log))
            read_s, read_cpu = time.perf_counter() - t0, time.process_time() - c0
            t0, c0 = time.perf_counter(), time.process_time()
            rows = sum(len(page.rows) for page in read_pages(log))
            rows_s, rows_cpu = time.perf_counter() - t0, time.process_time() - c0
            text = io.StringIO()
            t0, c0 = time.perf_counter(), time.process_time()
            export_jsonl(log, text)
            jsonl_s, jsonl_cpu = time.perf_counter() - t0, time.process_time() - c0
            mcap = timed_mcap(log, derived=True)
            plain = timed_mcap(log, derived=False)
            through_events = {
                "jsonl": timed_cpu(lambda: write_jsonl(read_slice(log), io.StringIO()), events),
                "mcap": timed_cpu(lambda: write_mcap(read_slice(log), io.BytesIO()), events),
                "mcap_no_derived": timed_cpu(
                    lambda: write_mcap(read_slice(log), io.BytesIO(), derived=False), events
                ),
            }
            same_run = compare(log, events) if baseline else None
        against_before = against(before, db) if before is not None else None
    world = PusherWorld()
    _, info = world.reset(seed=0)
    frames = 200
    t0 = time.perf_counter()
    for t in range(frames):
        _, feedback, info = world.step(t % 4)
        draw_world(world, info, Caption(t, "x", None, feedback))
    draw_s = time.perf_counter() - t0
    return {
        "machine": {"python": platform.python_version(), "processor": platform.machine()},
        "steps": steps,
        "events": events,
        "read": {
            "seconds": round(read_s, 3),
            "cpu_seconds": round(read_cpu, 3),
            "events_per_s": round(read / read_s),
            "events_per_cpu_s": round(read / read_cpu),
        },
        "read_rows": {
            "seconds": round(rows_s, 3),
            "cpu_seconds": round(rows_cpu, 3),
            "events_per_s": round(rows / rows_s),
            "events_per_cpu_s": round(rows / rows_cpu),
        },
        "jsonl": {
            "seconds": round(jsonl_s, 3),
            "cpu_seconds": round(jsonl_cpu, 3),
            "events_per_s": round(events / jsonl_s),
            "events_per_cpu_s": round(events / jsonl_cpu),
            "bytes": len(text.getvalue().encode()),
        },
        "mcap": mcap,
        "mcap_no_derived": plain,
        "through_events": through_events,
        "before_and_now": same_run,
        "against_before": against_before,
        "load_average": list(os.getloadavg()),
        "draw_pusher_frames_per_s": round(frames / draw_s),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "export.json")
    parser.add_argument(
        "--no-baseline",
        action="store_true",
        help="skip timing the exports before the chunked writer (bench/export_baseline.py)",
    )
    parser.add_argument(
        "--before",
        type=Path,
        help="a source tree of an earlier sct whose exporters to time in the same run",
    )
    parser.add_argument("--time-exporters", metavar="DB", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.time_exporters:  # a child of --before: this tree's exporters on the log DB
        print(json.dumps(exporters(args.time_exporters)))
        sys.exit(0)
    if args.before is not None and not (args.before / "store" / "mcap.py").is_file():
        parser.error(f"--before {args.before}: not a source tree of sct (no store/mcap.py)")
    result = main(args.steps, baseline=not args.no_baseline, before=args.before)
    text = json.dumps(result, indent=2)
    print(text)
    args.out.write_text(text + "\n")
