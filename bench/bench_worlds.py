"""Steps per second of each simulated world under random actions (not a test).

Steps the arena (section III-A) and the pusher (section III-B) of :mod:`adapters.sim` with
uniformly random actions for a few seconds each, and prints the result as JSON and writes it to
``bench/results/worlds.json``. Floors: arena >= 5,000 steps/s, pusher >= 1,000 steps/s.

    python bench/bench_worlds.py [--seconds 3] [--out bench/results/worlds.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.world import World

FLOORS: dict[str, float] = {"arena": 5_000.0, "pusher": 1_000.0}
WORLDS: dict[str, Callable[[], World]] = {
    "arena": lambda: ArenaWorld(pole_speed_deg=1.0),
    "pusher": PusherWorld,
}


def bench_world(make: Callable[[], World], seconds: float, seed: int = 0) -> dict[str, float]:
    """Step one world with random actions for about ``seconds``; steps/s and counts."""
    world = make()
    world.reset(seed=seed)
    rng = np.random.default_rng(seed)
    steps = rewards = 0
    start = time.perf_counter()
    deadline = start + seconds
    while time.perf_counter() < deadline:
        for action in rng.integers(0, world.n_actions, size=500).tolist():
            rewards += world.step(action)[1] > 0
        steps += 500
    elapsed = time.perf_counter() - start
    world.close()
    return {"steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed, "rewards": rewards}


def main(seconds: float = 3.0, out: Path = Path("bench/results/worlds.json")) -> dict[str, object]:
    """Bench every world, print the JSON and write it to ``out``."""
    results: dict[str, object] = {
        name: {**bench_world(make, seconds), "floor_steps_per_s": FLOORS[name]}
        for name, make in WORLDS.items()
    }
    report = {"python": platform.python_version(), "machine": platform.machine(), **results}
    text = json.dumps(report, indent=2)
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    return report


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per world")
    parser.add_argument("--out", type=Path, default=Path("bench/results/worlds.json"))
    args = parser.parse_args()
    main(args.seconds, args.out)
