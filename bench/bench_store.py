"""Benchmark of the event log: batched and single appends, replay vs a plain sqlite3 read.

    .venv/bin/python bench/bench_store.py [--steps 1000000] [--episode 1000] [--keep FILE]

Writes JSON to stdout and to bench/results/store.json.  Every ratio compares figures of the
same run on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sqlite3
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model.events import Event, ObsEvent  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from sensorimotor.store.replay import replay  # noqa: E402
from sensorimotor.store.scan import scan_log  # noqa: E402
from sensorimotor.store.snapshots import save_snapshot  # noqa: E402
from sensorimotor.store.writer import BatchWriter  # noqa: E402
from tests.synthetic import walk_events  # noqa: E402


def fresh(folder: Path, name: str) -> Path:
    path = folder / name
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)
    SqlLog.open(str(path)).close()
    return path


def obs(n: int, start: int = 0) -> list[Event]:
    return [ObsEvent(run="bench", agent="a", t=start + i, s=i % 5) for i in range(n)]


def batched(folder: Path, n: int) -> dict[str, float]:
    events = obs(n)
    out: dict[str, float] = {}
    for per_submit in (1, 100):
        path = fresh(folder, f"batched-{per_submit}.db")
        with BatchWriter(lambda p=path: SqlLog.open(str(p))) as writer:
            t0 = time.perf_counter()
            ticket = None
            for i in range(0, n, per_submit):
                ticket = writer.submit(events[i : i + per_submit])
            assert ticket is not None
            ticket.result()
            out[f"writer_{per_submit}_per_submit_events_per_s"] = n / (time.perf_counter() - t0)
    path = fresh(folder, "direct.db")
    with SqlLog.open(str(path)) as log:
        t0 = time.perf_counter()
        for i in range(0, n, 500):
            log.append(events[i : i + 500])
        out["direct_500_per_commit_events_per_s"] = n / (time.perf_counter() - t0)
    return out


def single(folder: Path, n: int, synchronous: str) -> dict[str, float]:
    path = fresh(folder, f"single-{synchronous}.db")
    events = obs(n)
    times = []
    with SqlLog.open(str(path), synchronous=synchronous) as log:  # type: ignore[arg-type]
        for e in events:
            t0 = time.perf_counter()
            log.append([e])
            times.append(time.perf_counter() - t0)
    times.sort()
    return {
        "median_us": statistics.median(times) * 1e6,
        "p99_us": times[int(len(times) * 0.99)] * 1e6,
    }


def build(path: Path, steps: int, episode: int) -> float:
    t0 = time.perf_counter()
    with SqlLog.open(str(path)) as log:
        buf: list[Event] = []
        for event in walk_events(steps, episode=episode, seed=0):
            buf.append(event)
            if len(buf) >= 20_000:
                log.append(buf)
                buf = []
        log.append(buf)
    return time.perf_counter() - t0


def best(fn: Callable[[], Any], tries: int = 2) -> tuple[float, Any]:
    results = []
    for _ in range(tries):
        t0 = time.perf_counter()
        value = fn()
        results.append((time.perf_counter() - t0, value))
    return min(results, key=lambda r: r[0])


def plain_read(path: Path) -> int:
    con = sqlite3.connect(path)
    try:
        rows = con.execute(
            "SELECT seq, stream, kind, t, x, label FROM sct_events ORDER BY seq"
        ).fetchall()
        return len(rows)
    finally:
        con.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--episode", type=int, default=1000, help="steps per episode")
    parser.add_argument("--append-events", type=int, default=300_000)
    parser.add_argument("--keep", type=Path, default=None, help="reuse/keep the replay log here")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "bench" / "results" / "sensorimotor.store.json"
    )
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="sct-bench-") as tmp:
        folder = Path(tmp)
        result: dict[str, Any] = {
            "machine": {
                "python": platform.python_version(),
                "sqlite": sqlite3.sqlite_version,
                "cpus": os.cpu_count(),
                "platform": platform.platform(),
            },
            "append": batched(folder, args.append_events),
            "single_append_commit": {
                "NORMAL": single(folder, 20_000, "NORMAL"),
                "FULL": single(folder, 5_000, "FULL"),
            },
        }
        path = args.keep or folder / "replay.db"
        built = None
        if not path.exists():
            built = build(path, args.steps, args.episode)
        with SqlLog.open(str(path), create=False) as log:
            events = log.last_seq()
            plain_s, rows = best(lambda: plain_read(path))
            scan_s, _ = best(lambda: scan_log(log))
            replay_s, res = best(lambda: replay(log, histories=(1, 2, 3), use_snapshots=False))
            save_snapshot(log, res.fold, res.last_seq)
            resume_s, resumed = best(lambda: replay(log, histories=(1, 2, 3)))
        steps = res.fold.summary()["agents"][0]["steps"]
        result["replay"] = {
            "steps": steps,
            "events": events,
            "episode_steps": args.episode,
            "histories": [1, 2, 3],
            "build_log_s": built,
            "plain_sqlite3_read_s": plain_s,
            "plain_sqlite3_rows": rows,
            "scan_columns_s": scan_s,
            "replay_s": replay_s,
            "fold_s": replay_s - scan_s,
            "replay_over_plain_read": replay_s / plain_s,
            "scan_over_plain_read": scan_s / plain_s,
            "resume_from_snapshot_s": resume_s,
            "resumed_from_seq": resumed.snapshot_seq,
        }
    text = json.dumps(result, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
