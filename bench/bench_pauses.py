"""Pauses in handling one observation: garbage collection with a large model in memory.

    .venv/bin/python -m bench.bench_pauses [--counts 1000000 10000000] [--steps 100000]
        [--history 1 2 3 12 16 20 --sensors 5]

For each size, a model is filled with random steps to that many stored SMC counts; then each
timed step does what the service does for one observation besides the log: decode the
message, fold the observation, select the action, encode it.  Three settings in the same run:
Python's default garbage collector; ``gc.freeze()`` after the fill (the model's objects move to
a generation the collector never scans); and the default thresholds raised tenfold.  Also the
time of one full ``gc.collect()`` with and without the freeze.  Each setting reports the
median, p99, p99.9 and longest step and the number of steps over 1 ms and over 10 ms, by the
wall clock and by the thread's CPU time (``cpu_``).
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from bench.bench_model import HISTORIES, fill
from sct_model import SMCModel
from sct_model.events import ActionEvent, ObsEvent
from sensorimotor.services import protocol


def handle_steps(model: SMCModel, steps: int, rng: np.random.Generator) -> dict[str, float]:
    """Time ``steps`` observations, each by the wall clock and by the thread's CPU time (the
    CPU time leaves out the time the thread waits for a core, which on a shared machine is
    most of a long wall-clock step)."""
    obs = rng.integers(model.n_sensors, size=steps).tolist()
    wall = np.empty(steps, dtype=np.int64)
    cpu = np.empty(steps, dtype=np.int64)
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    d = model.select(rng)
    for i in range(steps):
        payload = protocol.encode_event(ObsEvent(run="r", agent="a", t=i + 1, s=obs[i]))
        t0, c0 = clock(), cpu_clock()
        event = protocol.decode_event(payload, "a", "obs")
        model.step(d.action, event.s)  # type: ignore[attr-defined]
        d = model.select(rng)
        protocol.encode_event(ActionEvent(run="r", agent="a", t=i + 1, a=d.action))
        cpu[i] = cpu_clock() - c0
        wall[i] = clock() - t0
    out = _summary(wall / 1e6, "")
    out.update(_summary(cpu / 1e6, "cpu_"))
    return out


def _summary(ms: npt.NDArray[np.float64], prefix: str) -> dict[str, float]:
    return {
        f"{prefix}median_ms": round(float(np.median(ms)), 4),
        f"{prefix}p99_ms": round(float(np.percentile(ms, 99)), 4),
        f"{prefix}p99.9_ms": round(float(np.percentile(ms, 99.9)), 3),
        f"{prefix}max_ms": round(float(ms.max()), 3),
        f"{prefix}over_1ms": int(np.count_nonzero(ms > 1.0)),
        f"{prefix}over_10ms": int(np.count_nonzero(ms > 10.0)),
    }


def full_collect_ms() -> float:
    t0 = time.perf_counter()
    gc.collect()
    return round((time.perf_counter() - t0) * 1000, 2)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--counts", type=int, nargs="+", default=[1_000_000])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--history", type=int, nargs="+", default=list(HISTORIES))
    ap.add_argument("--sensors", type=int, default=16, help="readings (16; the pusher has 5)")
    ap.add_argument("--out", type=Path, default=Path("bench/results/pauses.json"))
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    default = gc.get_threshold()
    for target in args.counts:
        rng = np.random.default_rng(0)
        model = SMCModel(8, args.sensors, tuple(args.history))
        fill(model, target, rng)
        row: dict[str, Any] = {
            "history": args.history,
            "sensors": args.sensors,
            "smc_counts": sum(model.n_smcs(h) for h in model.histories),
        }
        row["gc_objects"] = len(gc.get_objects())
        row["full_collect_ms"] = full_collect_ms()
        row["default"] = handle_steps(model, args.steps, rng)
        gc.set_threshold(default[0] * 10, default[1] * 10, default[2] * 10)
        row["thresholds_x10"] = handle_steps(model, args.steps, rng)
        gc.set_threshold(*default)
        gc.freeze()
        row["full_collect_ms_frozen"] = full_collect_ms()
        row["frozen"] = handle_steps(model, args.steps, rng)
        gc.unfreeze()
        print(json.dumps(row), flush=True)
        for name in ("default", "thresholds_x10", "frozen"):
            r = row[name]
            print(
                f"{row['smc_counts']:>11,} counts {name:>14}: max {r['max_ms']} ms, "
                f"p99.9 {r['p99.9_ms']} ms, p99 {r['p99_ms']} ms, {r['over_1ms']} over 1 ms "
                f"(CPU time: max {r['cpu_max_ms']} ms, p99.9 {r['cpu_p99.9_ms']} ms, "
                f"{r['cpu_over_1ms']} over 1 ms)",
                flush=True,
            )
        rows.append(row)
        del model
        gc.collect()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
