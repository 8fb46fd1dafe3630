"""Benchmark of the SMC model: step + select latency, batch-fold rate, bytes per count.

    .venv/bin/python bench/bench_model.py [--quick] [--out bench/results/model.json]

Prints JSON and writes it to ``--out``.  The batch fold is compared with a plain numpy
``np.unique`` fold of the same keys in the same process (the ceiling to approach).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from sct_model import SMCModel
from sct_model.context import KeySpace

HISTORIES = (1, 2, 3)


def fill(model: SMCModel, target: int, rng: np.random.Generator) -> int:
    """Fold random steps in batches until the model holds ``target`` SMC counts."""
    model.reset(0)
    steps = 0
    batch = max(10_000, target // 4)
    while sum(model.n_smcs(h) for h in model.histories) < target:
        a = rng.integers(model.n_actions, size=batch)
        s = rng.integers(model.n_sensors, size=batch)
        model.extend(a, s)
        steps += batch
    return steps


def step_latency(model: SMCModel, rng: np.random.Generator, steps: int) -> dict[str, float]:
    """Fold one step and select the next action, timed together, in the filled model."""
    obs = rng.integers(model.n_sensors, size=steps).tolist()
    times = np.empty(steps, dtype=np.int64)
    clock = time.perf_counter_ns
    d = model.select(rng)
    for i in range(steps):
        t0 = clock()
        model.step(d.action, obs[i])
        d = model.select(rng)
        times[i] = clock() - t0
    us = times / 1000.0
    return {
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(us.mean()),
    }


def batch_fold(steps: int, rng: np.random.Generator, repeats: int = 3) -> dict[str, float]:
    a = rng.integers(8, size=steps)
    s = rng.integers(5, size=steps + 1)
    best_model = best_numpy = float("inf")
    for _ in range(repeats):
        m = SMCModel(8, 5, HISTORIES, belief=None)
        m.reset(int(s[0]))
        t0 = time.perf_counter()
        m.extend(a, s[1:])
        best_model = min(best_model, time.perf_counter() - t0)
        # baseline: the same keys, counted with a plain np.unique per history length
        ks = KeySpace.create(8, 5, HISTORIES)
        t0 = time.perf_counter()
        for i in range(len(HISTORIES)):
            np.unique(ks.smc_keys(i, s, a), return_counts=True)
        best_numpy = min(best_numpy, time.perf_counter() - t0)
    labelled = SMCModel(8, 5, HISTORIES)
    labelled.reset(int(s[0]))
    objects = np.where(rng.random(steps) < 0.5, "can", "box").tolist()
    t0 = time.perf_counter()
    labelled.extend(a, s[1:], objects=objects)
    with_objects = time.perf_counter() - t0
    return {
        "steps": steps,
        "model_steps_per_s": steps / best_model,
        "numpy_unique_steps_per_s": steps / best_numpy,
        "ratio_to_numpy_unique": best_numpy / best_model,
        "with_two_objects_and_belief_steps_per_s": steps / with_objects,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument("--out", type=Path, default=Path("bench/results/model.json"))
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    sizes = (10_000, 100_000) if args.quick else (10_000, 1_000_000, 10_000_000)
    latency: dict[str, Any] = {}
    memory: dict[str, Any] = {}
    for target in sizes:
        model = SMCModel(8, 5, HISTORIES, belief=None)
        steps = fill(model, target, rng)
        counts = folded_counts = sum(model.n_smcs(h) for h in HISTORIES)
        folded = model.nbytes()
        latency[str(target)] = step_latency(model, rng, 5_000 if args.quick else 50_000)
        latency[str(target)]["smc_counts"] = counts
        # after stepping, as a live agent holds it: the SMC arrays and the per-context rows
        counts = sum(model.n_smcs(h) for h in HISTORIES)
        held = model.nbytes()
        memory[str(target)] = {
            "smc_counts": counts,
            "contexts": sum(model.n_contexts(h) for h in HISTORIES),
            "steps_folded": steps,
            "bytes": held,
            "bytes_per_count": held / counts,
            "smc_counts_folded": folded_counts,
            "bytes_per_count_folded_only": folded / folded_counts,
            "bytes_per_count_with_episode": (held + 14 * steps) / counts,
        }
        del model
    result = {
        "benchmark": "model",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "histories": list(HISTORIES),
        "world": {"n_actions": 8, "n_sensors": 5},
        "step_plus_select": latency,
        "memory": memory,
        "batch_fold": batch_fold(100_000 if args.quick else 1_000_000, rng),
    }
    text = json.dumps(result, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
