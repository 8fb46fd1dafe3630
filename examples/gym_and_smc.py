"""A Gymnasium agent and the SMC agent on the same Gymnasium environment.

    pip install 'sensorimotor[gym]'
    python examples/gym_and_smc.py --steps 20000

Both act in ``sensorimotor/Pusher-v0`` (the pusher robot of III-B) from the same seed, one
episode of ``--steps`` steps, choosing only actions the mask in ``info`` allows: a tabular
Q-learner over the observation (the usual RL baseline, which sees only the current sensor
value) and the SMC model (the decision schema of Fig. 2, over contexts of past actions and
observations). Printed: reward per step and the share of objects pushed to the correct side
(cans right, boxes left) in the second half of the run.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium
import numpy as np

import sensorimotor.adapters.sim.gym  # noqa: F401 - registers sensorimotor/Pusher-v0
from sct_model import SMCModel

CORRECT = {"can": "right", "box": "left"}


class QLearner:
    """Epsilon-greedy tabular Q-learning over the observation, within the action mask."""

    def __init__(self, n_obs: int, n_actions: int, rng: np.random.Generator) -> None:
        self.q = np.zeros((n_obs, n_actions))
        self.rng = rng
        self.alpha, self.gamma, self.epsilon = 0.1, 0.9, 0.1

    def act(self, obs: int, mask: np.ndarray) -> int:
        allowed = np.flatnonzero(mask)
        if self.rng.random() < self.epsilon:
            return int(self.rng.choice(allowed))
        values = self.q[obs, allowed]
        return int(self.rng.choice(allowed[values == values.max()]))

    def learn(self, obs: int, action: int, reward: float, nxt: int) -> None:
        target = reward + self.gamma * self.q[nxt].max()
        self.q[obs, action] += self.alpha * (target - self.q[obs, action])


def run(agent: str, steps: int, seed: int) -> dict[str, Any]:
    env = gymnasium.make("sensorimotor/Pusher-v0", max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    q = QLearner(int(env.observation_space.n), int(env.action_space.n), rng)
    smc = SMCModel(int(env.action_space.n), int(env.observation_space.n), (1, 2, 3))
    smc.reset(int(obs))
    total = 0.0
    correct = pushed = 0
    for t in range(steps):
        if agent == "smc":
            action = smc.select(rng, allowed=info["action_mask"].astype(bool)).action
        else:
            action = q.act(int(obs), info["action_mask"])
        nxt, reward, terminated, truncated, info = env.step(action)
        if agent == "smc":
            smc.step(action, int(nxt), reward=int(reward), obj=info["object"])
        else:
            q.learn(int(obs), action, float(reward), int(nxt))
        obs = nxt
        total += float(reward)
        if info["pushed"] is not None and t >= steps // 2:
            label, side = info["pushed"]
            pushed += 1
            correct += CORRECT.get(label) == side
        if terminated or truncated:
            break
    env.close()
    return {
        "reward per step": round(total / steps, 3),
        "pushes (second half)": pushed,
        "correct side": round(correct / pushed, 3) if pushed else None,
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for agent in ("q-learning", "smc"):
        print(f"{agent}: {run(agent, args.steps, args.seed)}")
