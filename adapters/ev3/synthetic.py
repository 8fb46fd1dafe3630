"""The synthetic brick trace shipped with sct: the EV3 adapter on the fake brick, recorded.

``python -m sensorimotor.adapters.ev3.synthetic [PATH]`` runs an
:class:`~sensorimotor.adapters.ev3.robot.EV3PusherWorld` on a
:class:`~sensorimotor.adapters.ev3.fake.FakeBrick` (the simulated pusher's physics, 40 times faster
than a robot) for a fixed, seeded sequence of possible actions and records every frame, reply, reset
and step (:mod:`sensorimotor.adapters.ev3.trace`); by default into
``adapters/ev3/traces/synthetic.jsonl``, the package data that the replay test and ``sct ev3
replay`` use without a robot. A trace recorded from a real brick has the same form and replays the
same way.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sensorimotor.adapters.ev3.config import RobotConfig, robot_from_dict
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.trace import SHIPPED, TraceRecorder

__all__ = ["SYNTHETIC_ROBOT", "record_synthetic"]

SYNTHETIC_ROBOT: dict[str, dict[str, object]] = {
    "sensor": {"sample_hz": 1000.0},
    "drive": {"timeout_s": 1.0},
    "arms": {"timeout_s": 1.0},
    "fake": {"time_scale": 40.0, "seed": 5},
}
"""The robot file of the synthetic trace: the default robot, sampled and timed for a fake
brick 40 times faster than a robot (25 samples per brick second)."""


def record_synthetic(path: str | Path, *, steps: int = 30, seed: int = 7) -> RobotConfig:
    """Record ``steps`` seeded steps of the EV3 world on a fake brick into ``path``."""
    config = robot_from_dict(SYNTHETIC_ROBOT, source="synthetic robot")
    rng = np.random.default_rng(seed)
    with FakeBrick(config, beacon=False, serial="00165300C0DE") as brick:
        robot = brick.robot_config("tcp")
        note = f"synthetic: EV3PusherWorld on the fake brick, {steps} steps, seed {seed}"
        with TraceRecorder(path, robot, note=note) as recorder:
            world = EV3PusherWorld(robot, trace=recorder)
            with brick.state() as body:
                body.on_place = world.place
                world.place(body.object_label)
            with world:
                world.reset(seed=seed)
                for _ in range(steps):
                    possible = [a for a, ok in enumerate(world.action_mask()) if ok]
                    world.step(int(rng.choice(possible)))
    return robot


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else Path(__file__).with_name("traces") / SHIPPED
    record_synthetic(path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
