"""What a step's append costs on PostgreSQL, message by message: the server's share.

    .venv/bin/python bench/bench_pg_step.py [--pg URL] [--steps 1000] [--rounds 2]
        [--out bench/results/pg_step.json]

On a fresh schema of the log's layout (made by ``SqlLog.open``, dropped after), one stream,
each variant sends ``--steps`` steps of two rows, one message, one transaction and one round
trip a step (store/pgstep.py ``transact``), the variants in turn ``--rounds`` times:
wall-clock µs a step.

- ``bare``: a two-row ``INSERT ... VALUES`` in autocommit (the limit's commit loop,
  bench_fleet.py ``--limit``);
- ``locked``: the log's table lock and the same INSERT;
- ``arrays``: the lock and the INSERT of column arrays (unnest, ON CONFLICT, RETURNING)
  without the write discipline's guard;
- ``planned``: the one-trip message as the log sent it before (guard and arrays, planned at
  every step);
- ``prepared_custom``: the same prepared once, PostgreSQL's default plan choice (which plans
  each EXECUTE afresh for this statement);
- ``prepared_generic``: prepared, the generic plan forced for the transaction: the log's way
  (``SqlLog._one_trip``);
- ``append``: ``SqlLog.append`` of an observation and its action (what the service calls),
  with its client CPU a step; ``--append-only`` runs this alone, so that an older tree on
  ``PYTHONPATH`` (run from its checkout) gives its figure in the same minute.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psycopg

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.store.log import SqlLog
from sensorimotor.store.sqltext import _PG_UNNEST, STATEMENTS

GENERIC = "SET LOCAL plan_cache_mode = force_generic_plan; "


def _arrays(t: int) -> list[str]:
    """The ten column arrays of a step's two rows (stream 1, episode 1, kinds 0 and 1)."""
    pairs = [(1, 1), (1, 1), (0, 1), (1, 1), (t, t), (t % 5, t % 4), (0, 0), (0, 0), (5, 5)]
    return [f"'{{{a},{b}}}'" for a, b in pairs] + ["'{NULL,NULL}'"]


def messages(conn: Any) -> dict[str, Callable[[int, int], bytes]]:
    """Each variant: (t, the stream's head) -> the step's message."""
    from sensorimotor.store import pgstep  # (not in a tree before it: --append-only there)

    sql = STATEMENTS["postgresql"]
    cols = "stream, ep, kind, v, t, x, label, dig, at, payload"
    guarded = str(sql.insert_columns_if_at)
    for name in ("sct_bench_custom", "sct_bench_generic"):
        pgstep.transact(conn, f"PREPARE {name} AS {pgstep.numbered(guarded)}".encode())

    def bare(t: int, _head: int) -> bytes:
        return (
            f"INSERT INTO sct_events ({cols}) VALUES "
            f"(1,1,0,1,{t},{t % 5},0,0,5,NULL),(1,1,1,1,{t},{t % 4},0,0,5,NULL)"
        ).encode()

    def locked(t: int, head: int) -> bytes:
        return sql.begin_write.encode() + b"; " + bare(t, head)

    def arrays(t: int, _head: int) -> bytes:
        insert = _PG_UNNEST % tuple(_arrays(t))
        tail = " ORDER BY u.n ON CONFLICT DO NOTHING RETURNING seq, stream"
        return f"{sql.begin_write}; {insert}{tail}".encode()

    def literals(t: int, head: int) -> list[str]:
        return ["'{1}'", f"'{{{head}}}'", *_arrays(t)]

    def planned(t: int, head: int) -> bytes:
        insert = guarded % tuple(literals(t, head))
        return f"{sql.begin_write}; {insert}".encode()

    def prepared(name: str, generic: str) -> Callable[[int, int], bytes]:
        def make(t: int, head: int) -> bytes:
            args = ", ".join(literals(t, head))
            return f"{sql.begin_write}; {generic}EXECUTE {name}({args})".encode()

        return make

    return {
        "bare": bare,
        "locked": locked,
        "arrays": arrays,
        "planned": planned,
        "prepared_custom": prepared("sct_bench_custom", ""),
        "prepared_generic": prepared("sct_bench_generic", GENERIC),
    }


def _run(agent: str) -> RunEvent:
    return RunEvent(
        run="bench", agent=agent, world="w", n_actions=4, n_sensors=5, histories=(1,), seed=0
    )


def appends(url: str, steps: int) -> dict[str, float]:
    """``SqlLog.append`` of a step, on its own stream: wall and client CPU µs a step."""
    with SqlLog.open(url) as log:
        log.append([_run("append")])
        events = [
            [
                ObsEvent(run="bench", agent="append", t=t, s=t % 5),
                ActionEvent(run="bench", agent="append", t=t, a=t % 4),
            ]
            for t in range(steps + 1)
        ]
        log.append(events[0])  # the caches
        wall, cpu = time.perf_counter(), time.thread_time()
        for step in events[1:]:
            if log.append(step).stored != 2:
                raise SystemExit("an append stored less than its step")
        return {
            "wall_us": (time.perf_counter() - wall) / steps * 1e6,
            "client_cpu_us": (time.thread_time() - cpu) / steps * 1e6,
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pg", default="postgresql://postgres@127.0.0.1:5432/test")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--append-only", action="store_true", help="only SqlLog.append (any tree: A/B)"
    )
    parser.add_argument("--out", type=Path, default=Path("bench/results/pg_step.json"))
    args = parser.parse_args()
    schema = "sct_bench_" + uuid.uuid4().hex[:8]
    url = args.pg.replace("postgresql://", "postgresql+psycopg://", 1)
    url += ("&" if "?" in url else "?") + f"options=-csearch_path%3D{schema}"
    with psycopg.connect(args.pg, autocommit=True) as admin:
        admin.execute(f"CREATE SCHEMA {schema}")
    results: dict[str, list[float]] = {}
    try:
        with SqlLog.open(url) as log:
            log.append([_run("a")])  # stream 1
        with psycopg.connect(args.pg, autocommit=True, options=f"-csearch_path={schema}") as conn:
            made, t = ({} if args.append_only else messages(conn)), 0
            for _ in range(args.rounds):
                for name, make in made.items():
                    rows = conn.execute("SELECT coalesce(max(seq), 0) FROM sct_events")
                    head = int(rows.fetchone()[0])  # type: ignore[index]
                    start = time.perf_counter()
                    for _ in range(args.steps):
                        t += 1
                        head = _head(name, _exchange(conn, make(t, head)), head)
                    spent = (time.perf_counter() - start) / args.steps * 1e6
                    results.setdefault(name, []).append(round(spent, 1))
            for _ in range(args.rounds):
                for key, value in appends(url, args.steps).items():
                    results.setdefault(f"append_{key}", []).append(round(value, 1))
    finally:
        with psycopg.connect(args.pg, autocommit=True) as admin:
            admin.execute(f"DROP SCHEMA {schema} CASCADE")
    out = {
        "benchmark": "a step's append on PostgreSQL, message by message (µs a step)",
        "steps": args.steps,
        "rounds": args.rounds,
        "load_average": os.getloadavg()[0],
        "us_per_step": results,
    }
    text = json.dumps(out, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


def _exchange(conn: Any, message: bytes) -> list[tuple[bytes | None, ...]]:
    from sensorimotor.store import pgstep

    return pgstep.transact(conn, message)


def _head(name: str, rows: list[tuple[bytes | None, ...]], head: int) -> int:
    """The stream's head after a guarded step (its INSERT's rows: the stream's count and
    last seq, and the guard's); a guarded step that stored nothing would time nothing."""
    if name not in ("planned", "prepared_custom", "prepared_generic"):
        return head
    moved = [(int(n or 0), int(last or 0)) for sid, n, last in rows if sid != b"0"]
    if [n for n, _last in moved] != [2]:
        raise SystemExit(f"{name}: the guarded INSERT stored {moved}, not the step's two rows")
    return moved[0][1]


if __name__ == "__main__":
    main()
