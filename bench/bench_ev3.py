"""The EV3 path on the fake brick: round trips, steps per second, replay speed (not a test).

* ``sample_rtt_ms``: one combined sample (ultrasonic, four tachos, four busy flags) over the
  TCP channel to the fake brick on loopback: median and 95th percentile of ``--samples`` reads;
* ``world_steps_per_s``: :class:`EV3PusherWorld` with random possible actions on the fake at
  40 times a robot's speed (1000 samples/s), for ``--seconds``;
* ``replay_frames_per_s``: the shipped synthetic trace replayed (no brick, no waiting).

Nothing here is a real brick: USB, Bluetooth and WiFi latencies need a robot (docs/ev3.md).

    python bench/bench_ev3.py [--samples 2000] [--seconds 3] [--out bench/results/ev3.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from sensorimotor.adapters.ev3.config import robot_from_dict
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.synthetic import SYNTHETIC_ROBOT
from sensorimotor.adapters.ev3.trace import replay, shipped_trace
from sensorimotor.adapters.ev3.transport import BrickTransport


def bench_samples(samples: int) -> dict[str, float]:
    config = robot_from_dict(SYNTHETIC_ROBOT, source="bench")
    with FakeBrick(config, beacon=False) as brick:
        link = BrickTransport(brick.robot_config("tcp"))
        link.connect()
        try:
            times = []
            for _ in range(samples):
                start = time.perf_counter()
                link.sample()
                times.append(time.perf_counter() - start)
        finally:
            link.close()
    times.sort()
    return {
        "samples": samples,
        "median_ms": 1000 * statistics.median(times),
        "p95_ms": 1000 * times[int(0.95 * len(times))],
    }


def bench_world(seconds: float, seed: int = 0) -> dict[str, float]:
    config = robot_from_dict(SYNTHETIC_ROBOT, source="bench")
    rng = np.random.default_rng(seed)
    with FakeBrick(config, beacon=False) as brick:
        world = EV3PusherWorld(brick.robot_config("tcp"))
        with world:
            world.reset(seed=seed)
            steps = 0
            start = time.perf_counter()
            while time.perf_counter() - start < seconds:
                possible = [a for a, ok in enumerate(world.action_mask()) if ok]
                world.step(int(rng.choice(possible)))
                steps += 1
            elapsed = time.perf_counter() - start
            frames = world.transport.frames
    return {"steps": steps, "steps_per_s": steps / elapsed, "frames_per_step": frames / steps}


def bench_replay() -> dict[str, float]:
    trace = shipped_trace()
    start = time.perf_counter()
    report = replay(trace)
    elapsed = time.perf_counter() - start
    assert report.ok, report.difference
    return {"frames": report.frames, "frames_per_s": report.frames / elapsed}


def main(samples: int, seconds: float, out: Path) -> dict[str, object]:
    report: dict[str, object] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "sample_rtt_ms": bench_samples(samples),
        "world_steps_per_s": bench_world(seconds),
        "replay_frames_per_s": bench_replay(),
    }
    text = json.dumps(report, indent=2)
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    return report


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--out", type=Path, default=Path("bench/results/ev3.json"))
    a = parser.parse_args()
    main(a.samples, a.seconds, a.out)
