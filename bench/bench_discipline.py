"""What the write discipline costs a service's commit: appends with and without expected
positions, on SQLite and PostgreSQL.

    .venv/bin/python bench/bench_discipline.py [--steps 3000] \
        [--out bench/results/discipline.json]

A service commits each step as one append of an observation and its action (a lone robot: a
burst of one).  This appends ``--steps`` such batches of one stream to a fresh log, once with
``Recorder.append(events)`` (no check) and once through a ``FoldWriter`` (the positions it
expects, checked under the write lock in the same transaction), alternating rounds so that
both meet the same machine load, and reports the median and 90th percentile of one append
and their ratio.  PostgreSQL (``$SCT_TEST_PG``, a fresh schema) where one answers.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import quote

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sct_model.events import ActionEvent, Event, ObsEvent, RunEvent  # noqa: E402
from sensorimotor.store.discipline import FoldWriter  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402
from tests.store.conftest import PG_URL, pg_unavailable  # noqa: E402


def batches(run: str, steps: int) -> list[list[Event]]:
    ids = {"run": run, "agent": "a"}
    out: list[list[Event]] = [
        [RunEvent(**ids, world="w", n_actions=3, n_sensors=4, histories=(1,), seed=1)]
    ]
    for t in range(steps):
        out.append([ObsEvent(**ids, t=t, s=t % 4), ActionEvent(**ids, t=t, a=t % 3, mode="x")])
    return out


def timed(url: str, steps: int, disciplined: bool) -> list[float]:
    with SqlLog.open(url) as log:
        append = FoldWriter(log, seen=log.last_seq()).append if disciplined else log.append
        out = []
        for batch in batches(f"{'d' if disciplined else 'p'}-{uuid.uuid4().hex[:8]}", steps):
            began = time.perf_counter()
            append(batch)
            out.append(time.perf_counter() - began)
        return out[1:]


def figures(url: str, steps: int, rounds: int) -> dict[str, Any]:
    plain: list[float] = []
    checked: list[float] = []
    for i in range(rounds):  # alternate, so both meet the same load
        for disciplined in (i % 2 == 0, i % 2 == 1):
            (checked if disciplined else plain).extend(timed(url, steps, disciplined))

    def stats(xs: list[float]) -> dict[str, float]:
        xs = sorted(xs)
        return {
            "median_us": round(statistics.median(xs) * 1e6, 1),
            "p90_us": round(xs[int(len(xs) * 0.9)] * 1e6, 1),
        }

    a, b = stats(plain), stats(checked)
    return {
        "plain": a,
        "expected_positions": b,
        "ratio_median": round(b["median_us"] / a["median_us"], 3),
        "appends_each": len(plain),
    }


def main(steps: int, rounds: int) -> dict[str, Any]:
    out: dict[str, Any] = {"steps": steps, "rounds": rounds, "python": platform.python_version()}
    with tempfile.TemporaryDirectory() as tmp:
        out["sqlite"] = figures(f"{tmp}/b.db", steps, rounds)
    why = pg_unavailable()
    if why:
        out["postgresql"] = f"skipped: {why}"
        return out
    import psycopg

    plain = PG_URL.replace("postgresql+psycopg://", "postgresql://", 1)
    schema = f"sct_bench_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    try:
        sep = "&" if "?" in PG_URL else "?"
        out["postgresql"] = figures(
            f"{PG_URL}{sep}options={quote(f'-csearch_path={schema}')}", steps, rounds
        )
    finally:
        with psycopg.connect(plain, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{schema}" CASCADE')
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    result = main(args.steps, args.rounds)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
