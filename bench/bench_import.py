"""Benchmark of ``sct log import`` against the raw append of the same events, in one run.

    .venv/bin/python bench/bench_import.py [--steps 200000] [--tries 2] [--raw]
        [--postgres postgresql+psycopg://postgres@127.0.0.1:5432/test]

Writes a JSON Lines export of ``--steps`` synthetic steps (tests/synthetic.py ``walk_events``:
obs, action and reward per step, episodes of 1,000 steps; about 3 events a step; ``--raw``:
every obs with raw values, as the pusher writes them), then, taking turns ``--tries`` times,
into a fresh log each time:

* ``raw_append``: the events of the file, already parsed, appended with one
  ``SqlLog.append`` (no check, no file to read): the floor under an import, what the writer
  itself costs;
* ``import``: ``sct log import``'s own function (``cli.log.import_main``): read and validate
  every line (a plain line into columns), check every event with the fold's rule before the
  log is opened and again after the log's streams, append the new ones in one transaction.

Best of the tries, wall clock and CPU time of the process (the machine is shared: CPU time is
the steadier figure); events/s and import / raw; and the CPU seconds of the import's steps
timed one at a time (``import_phases_cpu_seconds``: reading the file, the check before the
log is opened, the check after the log's streams with the append).  SQLite always;
PostgreSQL (a fresh schema per try) where a server answers at ``--postgres``.  Writes JSON to
stdout and to bench/results/import.json (``--out``), with the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, cast
from urllib.parse import quote

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model.events import Event, ObsEvent  # noqa: E402
from sensorimotor.cli.log import import_main  # noqa: E402
from sensorimotor.store.jsonl import read_jsonl, write_jsonl  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from sensorimotor.store.recorder import InMemoryRecorder  # noqa: E402
from tests.synthetic import walk_events  # noqa: E402

PG_DEFAULT = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def timed(fn: Callable[[], Any]) -> tuple[float, float]:
    """Wall-clock and CPU seconds of ``fn()``."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def timed_value(cpu: list[float], fn: Callable[[], Any]) -> Any:
    """``fn()``, its CPU seconds appended to ``cpu``."""
    c0 = time.process_time()
    value = fn()
    cpu.append(time.process_time() - c0)
    return value


@contextmanager
def sqlite_logs(folder: Path) -> Iterator[Callable[[], str]]:
    names = iter(range(1_000_000))

    def fresh() -> str:
        return str(folder / f"log{next(names)}.db")

    yield fresh


@contextmanager
def pg_logs(url: str) -> Iterator[Callable[[], str]]:
    import psycopg

    plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
    made: list[str] = []

    def fresh() -> str:
        schema = f"bench_import_{uuid.uuid4().hex[:10]}"
        with psycopg.connect(plain, autocommit=True) as conn:
            conn.execute(f'CREATE SCHEMA "{schema}"')
        made.append(schema)
        sep = "&" if "?" in url else "?"
        return f"{url}{sep}options={quote(f'-csearch_path={schema}')}"

    try:
        yield fresh
    finally:
        with psycopg.connect(plain, autocommit=True) as conn:
            for schema in made:
                conn.execute(f'DROP SCHEMA "{schema}" CASCADE')


def pg_answers(url: str) -> str | None:
    """Why PostgreSQL cannot be timed (None: it answers)."""
    try:
        import psycopg

        plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
        psycopg.connect(plain, connect_timeout=5).close()
    except Exception as exc:
        return str(exc).strip().splitlines()[0][:160]
    return None


def bench(fresh: Callable[[], str], path: Path, tries: int) -> dict[str, Any]:
    events = read_jsonl(path)
    n = len(events)

    def raw() -> None:
        with SqlLog.open(fresh()) as log:
            log.append(events)

    def imported() -> None:
        result = import_main(fresh(), str(path))
        assert result["stored"] == n, result

    phases: dict[str, list[float]] = {"read": [], "check_before": [], "check_and_append": []}
    try:
        from sensorimotor.store.jsonl import import_columns, read_columns
    except ImportError:  # an older tree (run by this script): its import has no such steps
        phases = {}

    def by_phase() -> None:
        """The import's steps one at a time (CPU seconds of each)."""
        if not phases:
            return
        batch, lines = cast("tuple[Any, int]", timed_value(phases["read"], read))
        timed_value(phases["check_before"], lambda: check_only(batch, lines))
        with SqlLog.open(fresh()) as log:
            timed_value(phases["check_and_append"], lambda: import_columns(log, batch, path, lines))

    def read() -> object:
        return read_columns(path)

    def check_only(batch: Any, lines: int) -> object:
        return import_columns(InMemoryRecorder(), batch, path, lines, check_only=True)

    runs: dict[str, list[tuple[float, float]]] = {"raw_append": [], "import": []}
    for _ in range(tries):
        runs["raw_append"].append(timed(raw))
        runs["import"].append(timed(imported))
        by_phase()
    out: dict[str, Any] = {"events": n}
    for name, times in runs.items():
        wall = min(w for w, _c in times)
        cpu = min(c for _w, c in times)
        out[name] = {
            "seconds": round(wall, 3),
            "cpu_seconds": round(cpu, 3),
            "events_per_s": round(n / wall),
            "events_per_cpu_s": round(n / cpu),
        }
    if phases:
        out["import_phases_cpu_seconds"] = {k: round(min(v), 3) for k, v in phases.items()}
    out["import_over_raw"] = round(out["import"]["seconds"] / out["raw_append"]["seconds"], 2)
    out["import_over_raw_cpu"] = round(
        out["import"]["cpu_seconds"] / out["raw_append"]["cpu_seconds"], 2
    )
    return out


def with_raw(events: Iterator[Event]) -> Iterator[Event]:
    """Every observation with raw values, as the pusher's (a payload: a line the import
    reads as an event)."""
    for event in events:
        yield replace(event, raw=(0.25, None)) if isinstance(event, ObsEvent) else event


def main(steps: int, tries: int, postgres: str | None, raw: bool = False) -> dict[str, Any]:
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine()},
        "steps": steps,
        "tries": tries,
        "raw": raw,
        "load_average_before": [round(x, 2) for x in os.getloadavg()],
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "walk.jsonl"
        with path.open("w", encoding="utf-8") as fh:
            walk = walk_events(steps, episode=1000, seed=0)
            write_jsonl(with_raw(walk) if raw else walk, fh)
        result["file_bytes"] = path.stat().st_size
        with sqlite_logs(Path(tmp)) as fresh:
            result["sqlite"] = bench(fresh, path, tries)
        if postgres is not None:
            why = pg_answers(postgres)
            if why is None:
                with pg_logs(postgres) as fresh:
                    result["postgresql"] = bench(fresh, path, tries)
            else:
                result["postgresql"] = {"skipped": why}
    result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--tries", type=int, default=2)
    parser.add_argument("--postgres", default=PG_DEFAULT, help="a URL, or 'none' to skip it")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "import.json")
    parser.add_argument("--raw", action="store_true", help="every obs with raw values")
    args = parser.parse_args()
    pg = None if args.postgres == "none" else args.postgres
    result = main(args.steps, args.tries, pg, args.raw)
    text = json.dumps(result, indent=2)
    print(text)
    args.out.write_text(text + "\n")
