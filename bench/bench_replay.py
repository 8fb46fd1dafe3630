"""Benchmark of ``sct replay --json`` as a process against a plain read of the same rows.

    .venv/bin/python bench/bench_replay.py [--steps 1000000] [--keep DIR] [--tries 3] [--only B]
        [--postgres postgresql+psycopg://postgres@127.0.0.1:5432/test] [--schema 1]

Builds two 1M-step logs once (one episode; 1,000 episodes of 1,000 steps), then times, each
as a fresh subprocess with its process start included: ``sct replay --json`` and a Python
process that reads the same rows with plain ``sqlite3`` (``SELECT seq, stream, kind, t, x,
label FROM sct_events ORDER BY seq``, ``fetchall``).  With ``--postgres`` the logs are
copied into a PostgreSQL schema and timed against a plain psycopg read of the same query.
Best of ``--tries`` (wall clock, and CPU time of all the process's threads), the plain read
and the replay taking turns; writes JSON to stdout and
to bench/results/replay.json (``--out``).  With ``--keep DIR`` the logs are built once and
reused, the PostgreSQL schemas too (``bench_replay_EPISODE``; drop them when done).
``--schema 1`` builds logs as schema version 1 wrote them (actions that name no episode, as an
import of an old JSONL export stores them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model.events import SCHEMA_VERSION, ActionEvent, Event  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from tests.synthetic import walk_events  # noqa: E402

QUERY = "SELECT seq, stream, kind, t, x, label FROM sct_events ORDER BY seq"
SQLITE_READ = (
    "import sqlite3, sys\n"
    "con = sqlite3.connect(sys.argv[1])\n"
    f"rows = con.execute({QUERY!r}).fetchall()\n"
    "con.close()\n"
    "print(len(rows))\n"
)
PSYCOPG_READ = (
    "import psycopg, sys\n"
    "with psycopg.connect(sys.argv[1]) as con:\n"
    "    con.execute('SET search_path TO ' + sys.argv[2])\n"
    f"    rows = con.execute({QUERY!r}).fetchall()\n"
    "print(len(rows))\n"
)
SCT = str(Path(sys.executable).with_name("sct"))


def build(url: str, steps: int, episode: int, schema: int = SCHEMA_VERSION) -> None:
    with SqlLog.open(url) as log:
        buf: list[Event] = []
        for event in walk_events(steps, episode=episode, seed=0):
            if schema == 1 and isinstance(event, ActionEvent):  # stored as version 1
                event = ActionEvent(run=event.run, agent=event.agent, t=event.t, a=event.a)
            buf.append(event)
            if len(buf) >= 20_000:
                log.append(buf)
                buf = []
        log.append(buf)


def timed(argv: list[str]) -> tuple[float, float, str]:
    """Wall-clock seconds, CPU seconds (user + system, all its threads) and stdout of a run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def compare(db: str, plain: list[str], tries: int) -> dict[str, Any]:
    """Best of ``tries`` of each, the two taking turns (a change in the machine's load
    between them then touches both alike)."""
    plain_s = replay_s = plain_cpu = replay_cpu = float("inf")
    rows = out = ""
    for _ in range(tries):
        seconds, cpu, rows = timed(plain)
        plain_s, plain_cpu = min(plain_s, seconds), min(plain_cpu, cpu)
        seconds, cpu, out = timed([SCT, "replay", "--db", db, "--json"])
        replay_s, replay_cpu = min(replay_s, seconds), min(replay_cpu, cpu)
    report = json.loads(out)
    return {
        "rows": int(rows),
        "steps": sum(a["steps"] for a in report["agents"]),
        "episodes": sum(a["episodes"] for a in report["agents"]),
        "plain_read_s": plain_s,
        "sct_replay_json_s": replay_s,
        "replay_over_plain_read": replay_s / plain_s,
        "plain_read_cpu_s": plain_cpu,
        "sct_replay_json_cpu_s": replay_cpu,
    }


def drop_schema(url: str, schema: str) -> None:
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(sa.text(f"DROP SCHEMA IF EXISTS {schema} CASCADE"))
    engine.dispose()


def postgres_copy(
    url: str,
    schema: str,
    steps: int,
    episode: int,
    reuse: bool = False,
    version: int = SCHEMA_VERSION,
) -> str:
    """The URL of a PostgreSQL log of ``steps`` steps in ``schema``: built afresh, or with
    ``reuse`` the one a kept earlier run left there (when it has the rows a build makes)."""
    import sqlalchemy as sa

    target = f"{url}?options=-csearch_path%3D{schema}"
    engine = sa.create_engine(url)
    try:
        if reuse:
            with engine.connect() as conn:
                found = conn.execute(
                    sa.text(
                        "SELECT count(*) FROM information_schema.tables "
                        "WHERE table_schema = :s AND table_name = 'sct_events'"
                    ),
                    {"s": schema},
                ).scalar()
                if found:
                    rows = conn.execute(sa.text(f"SELECT count(*) FROM {schema}.sct_events"))
                    if rows.scalar() == expected_rows(steps, episode):
                        return target
        with engine.begin() as conn:
            conn.execute(sa.text(f"DROP SCHEMA IF EXISTS {schema} CASCADE"))
            conn.execute(sa.text(f"CREATE SCHEMA {schema}"))
    finally:
        engine.dispose()
    build(target, steps, episode, version)
    return target


def expected_rows(steps: int, episode: int) -> int:
    """Events of :func:`build`'s log: run, phase and end; per step three (action, reward,
    observation); per episode an object event and the first observation."""
    return 3 + 3 * steps + 2 * -(-steps // episode)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--episode", type=int, default=1000, help="steps per episode (many)")
    parser.add_argument("--tries", type=int, default=3)
    parser.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="reuse/keep the SQLite logs here (and the PostgreSQL schemas: not dropped)",
    )
    parser.add_argument(
        "--only", choices=("sqlite", "postgres"), default=None, help="time one backend only"
    )
    parser.add_argument("--postgres", default=None, help="also time this PostgreSQL (URL)")
    parser.add_argument(
        "--schema",
        type=int,
        choices=(1, SCHEMA_VERSION),
        default=SCHEMA_VERSION,
        help="schema version of the logs' actions (1: they name no episode)",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    suffix = "" if args.schema == SCHEMA_VERSION else f"-v{args.schema}"
    out = args.out or ROOT / "bench" / "results" / f"replay{suffix}.json"

    result: dict[str, Any] = {
        "machine": {
            "python": platform.python_version(),
            "sqlite": sqlite3.sqlite_version,
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
        },
        "command": f"{SCT} replay --db LOG --json",
        "plain_read": QUERY,
        "schema": args.schema,
    }
    shapes = {"one_episode": args.steps, "many_episodes": args.episode}
    with tempfile.TemporaryDirectory(prefix="sct-bench-replay-") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name, episode in shapes.items() if args.only != "postgres" else ():
            path = folder / f"replay-{args.steps}-{episode}{suffix}.db"
            if not path.exists():
                build(str(path), args.steps, episode, args.schema)
            plain = [sys.executable, "-c", SQLITE_READ, str(path)]
            result[f"sqlite_{name}"] = compare(str(path), plain, args.tries)
        if args.postgres and args.only != "sqlite":
            for name, episode in shapes.items():
                schema = f"bench_replay_{episode}{suffix.replace('-', '_')}"
                target = postgres_copy(
                    args.postgres,
                    schema,
                    args.steps,
                    episode,
                    reuse=args.keep is not None,
                    version=args.schema,
                )
                dsn = args.postgres.replace("postgresql+psycopg://", "postgresql://")
                plain = [sys.executable, "-c", PSYCOPG_READ, dsn, schema]
                try:
                    result[f"postgres_{name}"] = compare(target, plain, args.tries)
                finally:
                    if args.keep is None:
                        drop_schema(args.postgres, schema)
    text = json.dumps(result, indent=2)
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
