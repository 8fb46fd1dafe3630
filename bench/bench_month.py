"""The month bench: a 10 Hz robot for ``--days`` days, written through the store's writer in
accelerated time, archived as it goes (issue 26: a daemon for months).

    .venv/bin/python bench/bench_month.py [--days 30] [--hz 10] [--out bench/results/month.json]

One run of one agent that never ends (a robot switched on for the month): per step obs(t) and
action(t) (the action names its episode), a reward for one step in ten, an episode every
10 minutes (6,000 steps) with an object event; synthetic values as tests/synthetic.py makes
them.  The events go through ``SqlLog.append`` (the store's writer: encoding, episode count,
idempotency key) in batches of ``--batch`` events, with the log's commit clock replaced by a
simulated one that advances 1/hz s a step (accelerated time: a day takes seconds).  At the end
of each simulated day ``sct log archive --keep-days 1``'s function archives, at the simulated
time, everything older than a day that is sealed (the run goes on, so its tail stays).

After the last day it measures, wall clock and CPU seconds each:

* the database's size (with its -wal), the archive's size and bytes per archived event, and
  for comparison the database's bytes per event before the first archive (the same events in
  SQLite, measured in this run);
* the replay of the last day (from the boundary's snapshot: the live rows), and of the whole
  history (no snapshot: every segment and the live rows);
* the serve's start (``services.start.start``, what ``sct serve`` folds before it listens)
  after the serve's periodic snapshot, written here 20,000 events before the end: a killed
  serve's worst case with ``--snapshot-every 20000``; and ``sct serve`` itself as a process,
  from its start to its "up" line (imports, the log's quick check, that fold, zenoh).

Writes JSON to stdout and to ``--out``.  The full month (26M steps, 57M events) is one command:
``bench/bench_month.py --days 30`` (about an hour on a loaded 2-core machine, well under
1 GB of disk).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model.events import (  # noqa: E402
    ActionEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.services.start import start  # noqa: E402
from sensorimotor.store import log as log_module  # noqa: E402
from sensorimotor.store.archiving import Retention, archive  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from sensorimotor.store.replay import replay  # noqa: E402
from sensorimotor.store.snapshots import save_snapshot  # noqa: E402

RUN, AGENT = "month", "robot"
N_ACTIONS, N_SENSORS = 8, 5
EPISODE_STEPS = 6_000
REWARD_SHARE = 0.1
SERVE_SNAPSHOT_EVERY = 20_000
START_MS = 1_767_225_600_000  # 2026-01-01 UTC


class Clock:
    """The simulated commit clock (unix ms)."""

    def __init__(self) -> None:
        self.ms = START_MS

    def __call__(self) -> int:
        return self.ms


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def robot_day(first: int, steps: int, seed: int) -> Iterator[tuple[int, list[Event]]]:
    """(step, events) for steps ``first .. first + steps - 1`` of the robot's run."""
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, N_ACTIONS, size=steps).tolist()
    noise = (rng.random(size=steps) < 0.1).tolist()
    random_s = rng.integers(0, N_SENSORS, size=steps).tolist()
    rewarded = (rng.random(size=steps) < REWARD_SHARE).tolist()
    values = rng.choice([-1, 1], size=steps).tolist()
    for k in range(steps):
        i = first + k
        out: list[Event] = []
        if i == 0:
            out.append(
                RunEvent(
                    run=RUN,
                    agent=AGENT,
                    world="robot10hz",
                    n_actions=N_ACTIONS,
                    n_sensors=N_SENSORS,
                    histories=(1, 2, 3),
                    seed=seed,
                )
            )
        t = i % EPISODE_STEPS
        ep = i // EPISODE_STEPS + 1
        if t == 0:
            label = ("can", "box")[ep % 2]
            out.append(ObjectEvent(run=RUN, agent=AGENT, t=0, label=label))
            out.append(ObsEvent(run=RUN, agent=AGENT, t=0, s=random_s[k]))
        a = acts[k]
        out.append(ActionEvent(run=RUN, agent=AGENT, t=t, a=a, mode="explore", episode=ep))
        if rewarded[k]:
            out.append(RewardEvent(run=RUN, agent=AGENT, t=t, value=values[k]))
        s = random_s[k] if noise[k] else (i + a) % N_SENSORS
        out.append(ObsEvent(run=RUN, agent=AGENT, t=t + 1, s=s))
        yield i, out


def size_of(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir() if p.is_file())
    return sum(
        Path(f"{path}{x}").stat().st_size for x in ("", "-wal") if Path(f"{path}{x}").exists()
    )


def held_in(log: SqlLog) -> dict[str, int]:
    """What the database's pages hold: the snapshots (how many, their bytes) and the free
    pages' bytes (SQLite reuses them for new rows)."""
    with log.read_tx() as conn:
        count, blobs = conn.exec_driver_sql(
            "SELECT count(*), coalesce(sum(length(blob)), 0) FROM sct_snapshots"
        ).one()
        free = conn.exec_driver_sql("PRAGMA freelist_count").scalar_one()
        page = conn.exec_driver_sql("PRAGMA page_size").scalar_one()
    return {"snapshots": int(count), "snapshot_bytes": int(blobs), "free_bytes": free * page}


def bench(folder: Path, days: float, hz: float, batch: int) -> dict[str, Any]:
    db = folder / "month.db"
    clock = Clock()
    log_module.now_ms = clock  # type: ignore[attr-defined]  # the writer's commit time
    per_day = round(86_400 * hz)
    step_ms = 1000.0 / hz
    total_steps = round(days * per_day)
    out: dict[str, Any] = {
        "days": days,
        "hz": hz,
        "steps_per_day": per_day,
        "steps": total_steps,
        "days_detail": [],
    }
    first_db_bytes_per_event = None
    with SqlLog.open(str(db)) as log:
        written = 0
        day = 0
        while written < total_steps:
            n = min(per_day, total_steps - written)
            pending: list[Event] = []
            w0, c0 = time.perf_counter(), time.process_time()
            events = 0
            for i, step_events in robot_day(written, n, seed=day):
                clock.ms = START_MS + int(i * step_ms)
                pending.extend(step_events)
                if len(pending) >= batch:
                    log.append(pending)
                    events += len(pending)
                    pending = []
            if pending:
                log.append(pending)
                events += len(pending)
            write_wall, write_cpu = time.perf_counter() - w0, time.process_time() - c0
            written += n
            day += 1
            if first_db_bytes_per_event is None:
                first_db_bytes_per_event = size_of(db) / log.last_seq()
            clock.ms = START_MS + int(written * step_ms)
            report, arch_wall, arch_cpu = timed(
                lambda: archive(log, Retention(keep_days=1), now=clock.ms)
            )
            out["days_detail"].append(
                {
                    "day": day,
                    "events": events,
                    "write_s": round(write_wall, 2),
                    "write_cpu_s": round(write_cpu, 2),
                    "events_per_s": round(events / write_wall),
                    "archive_s": round(arch_wall, 2),
                    "archive_cpu_s": round(arch_cpu, 2),
                    "archived_now": report.moved,
                    "live_events": report.live_events,
                    "db_bytes": size_of(db),
                    **held_in(log),
                    "archive_bytes": size_of(Path(report.folder)),
                }
            )
            print(json.dumps(out["days_detail"][-1]), file=sys.stderr)
        last = log.last_seq()
        with log.read_tx() as conn:
            live = int(conn.exec_driver_sql("SELECT count(*) FROM sct_events").scalar() or 0)
        archive_dir = Path(f"{db}.archive")
        archived = last - live
        out["events"] = last
        out["live_events"] = live
        out["archived_events"] = archived
        out["db_bytes"] = size_of(db)
        out["archive_bytes"] = size_of(archive_dir)
        out["segments"] = len(list(archive_dir.glob("seg-*.mcap")))
        out["archive_bytes_per_event"] = (
            round(out["archive_bytes"] / archived, 2) if archived else None
        )
        out["db_bytes_per_event_before_archive"] = round(first_db_bytes_per_event or 0, 1)
        day_result, wall, cpu = timed(lambda: replay(log, progress=False))
        out["replay_last_day"] = {
            "s": round(wall, 2),
            "cpu_s": round(cpu, 2),
            "folded": day_result.folded,
            "from_snapshot_seq": day_result.snapshot_seq,
        }
        whole, wall, cpu = timed(lambda: replay(log, use_snapshots=False, progress=False))
        out["replay_whole"] = {
            "s": round(wall, 2),
            "cpu_s": round(cpu, 2),
            "folded": whole.folded,
            "events_per_s": round(whole.folded / wall),
        }
        assert whole.fold.summary()["agents"] == day_result.fold.summary()["agents"]
        snap_seq = max(last - SERVE_SNAPSHOT_EVERY, 1)
        served = replay(log, upto=snap_seq, progress=False)  # what the serve held then
        save_snapshot(log, served.fold, snap_seq)
    with SqlLog.open(str(db), create=False) as again:  # as `sct serve` opens it
        begun, wall, cpu = timed(lambda: start(again))
    out["serve_start"] = {
        "s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "folded": begun.result.folded,
        "snapshot_events_before_end": last - snap_seq,
    }
    assert begun.result.fold.summary()["agents"] == whole.fold.summary()["agents"]
    out["serve_process_start"] = serve_process(db)
    return out


def serve_process(db: Path) -> dict[str, Any]:
    """``sct serve --db DB`` as a process: seconds from its start to the line that says it is
    up (imports, the log's quick check, the fold of the running runs, the zenoh session), and
    the seconds its own start line reports for the fold."""
    import socket
    import subprocess

    with socket.socket() as probe:  # a free loopback port for its zenoh listener
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command = [
        sys.executable,
        "-m",
        "sensorimotor",
        "serve",
        "--db",
        str(db),
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--snapshot-every",
        "0",
    ]
    w0 = time.perf_counter()
    with subprocess.Popen(command, stderr=subprocess.PIPE, text=True) as proc:
        assert proc.stderr is not None
        fold_s = None
        lines = []
        for line in proc.stderr:  # (a bench that fails here leaves the serve to its SIGTERM)
            lines.append(line.rstrip())
            found = re.search(r"resumed from .*? in ([0-9.]+) s", line)
            if found:
                fold_s = float(found.group(1))
            if " up: zenoh " in line:
                break
        up = time.perf_counter() - w0
        cpu = _cpu_of(proc.pid)
        proc.terminate()
        proc.wait(60)
    return {"s_to_up": round(up, 2), "cpu_s_to_up": cpu, "fold_s": fold_s, "lines": lines[-3:]}


def _cpu_of(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (Linux; None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return round((int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--days", type=float, default=30.0)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--batch", type=int, default=4096, help="events per append")
    parser.add_argument("--dir", default=None, help="where the log goes (default: a temp dir)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "month.json"))
    args = parser.parse_args()
    w0, c0 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        result = bench(Path(tmp), args.days, args.hz, args.batch)
    result["total_s"] = round(time.perf_counter() - w0, 1)
    result["total_cpu_s"] = round(time.process_time() - c0, 1)
    result["load_average"] = [round(x, 2) for x in os.getloadavg()]
    result["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count()}
    text = json.dumps(result, indent=2)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
