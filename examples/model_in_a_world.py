"""The SMC model and a simulated world in one loop, no service, no log (the fastest way in).

    python examples/model_in_a_world.py --steps 20000

The pusher robot (paper, III-B) learns which arm to lower and which way to push: the model
chooses each action by the decision schema of Fig. 2 within the world's action mask, and
learns from what the world returns (the next sensor value, the observer's feedback and, for
the per-object SMCs and belief, the label of the object in front).
"""

from __future__ import annotations

import argparse

import numpy as np

from sct_model import SMCModel
from sensorimotor.adapters.sim import PusherWorld


def main(steps: int, seed: int) -> dict[str, object]:
    world = PusherWorld()
    model = SMCModel(world.n_actions, world.n_sensors, histories=(1, 2, 3))
    rng = np.random.default_rng(seed)
    s, info = world.reset(seed=seed)
    model.reset(s)  # s(0) starts the episode
    rewards = penalties = 0
    for _ in range(steps):
        decision = model.select(rng, allowed=info["action_mask"])
        s, feedback, info = world.step(decision.action)
        model.step(decision.action, s, reward=feedback, obj=info["object"])
        rewards += feedback == 1
        penalties += feedback == -1
    pushed = world.push_counts
    world.close()
    return {
        "steps": steps,
        "rewards": rewards,
        "penalties": penalties,
        "pushed": pushed,  # cans should go right, boxes left
        "smcs": {h: model.n_smcs(h) for h in model.histories},
        "belief h=3": model.belief_values(3),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for key, value in main(args.steps, args.seed).items():
        print(f"{key}: {value}")
