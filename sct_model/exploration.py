"""Count-based exploration: a strategy that need not try every action in every context first.

The decision schema of Fig. 2 (:class:`~sct_model.selection.DecisionSchema`) explores until no
action is untried in the current context *at any history length*. The contexts of the longest
history are many (S**(h+1) * A**h possible), and every new one sends the agent back to
exploring: "for a large-scale application the simple switch to the exploitation of acquired
knowledge only after all possible actions in all observed contexts have been explored will not
work" (IV-B). :class:`CountBasedExploration` replaces the switch by one score per action:

1. Untried actions are tried first **at the shortest history length only** (its contexts are
   few, so this ends soon).
2. The reward and penalty probabilities of each action are estimated from every history length
   at once, by hierarchical shrinkage: starting from 0 at the root and going from the shortest
   to the longest history length h,
   ``r^h(a) = (N_reward(a, c^h) + k * r^{h-1}(a)) / (N(a, c^h) + k)`` (likewise the penalty,
   ``p^h``), so a long context seen a few times borrows the estimate of the shorter ones and
   one seen often speaks for itself; ``k`` is ``prior``.
3. A count-based novelty bonus at the longest history length,
   ``bonus / sqrt(1 + N(a, c^hmax))``, makes actions rarely tried in this very context worth a
   try, without insisting on all of them.
4. The action with the largest ``r(a) - p(a) + bonus(a)`` is chosen, ties at random.

Modes, as the schema's: ``"reward"`` when the chosen action is also the best without the
bonus and its reward estimate is positive; ``"penalty"`` when it is the best without the bonus
but nothing here has promised a reward (avoiding penalties); ``"explore"`` otherwise (untried
at the shortest history, or chosen for its bonus). Pure (standard library and numpy); all
randomness comes from the generator passed in.
"""

from __future__ import annotations

import math

import numpy as np

from sct_model.selection import STRATEGIES, ContextStats, Decision, shrunk_estimates

__all__ = ["CountBasedExploration"]


def _uniform(candidates: list[int], rng: np.random.Generator) -> int:
    if len(candidates) == 1:
        return candidates[0]
    return candidates[int(rng.random() * len(candidates))]


class CountBasedExploration:
    """Shrinkage estimates over history lengths plus a count bonus (module docstring)."""

    name = "count"

    def __init__(self, bonus: float = 0.3, prior: float = 2.0) -> None:
        if not bonus >= 0:
            raise ValueError(f"bonus {bonus!r}; allowed: a number >= 0")
        if not prior > 0:
            raise ValueError(f"prior {prior!r}; allowed: a number > 0")
        self.bonus = float(bonus)
        self.prior = float(prior)

    def estimates(self, stats: ContextStats) -> tuple[list[float], list[float]]:
        """The shrunk reward and penalty probability of every action (step 2)."""
        return shrunk_estimates(stats, self.prior)

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = [a for a, ok in enumerate(stats.allowed) if ok]
        if not stats.histories:
            return Decision(_uniform(allowed, rng), "explore")
        shortest = min(range(len(stats.histories)), key=lambda i: stats.histories[i])
        untried = [a for a in allowed if stats.n[shortest][a] == 0]
        if untried:
            return Decision(_uniform(untried, rng), "explore")
        longest = max(range(len(stats.histories)), key=lambda i: stats.histories[i])
        reward, penalty = self.estimates(stats)
        greedy = [reward[a] - penalty[a] for a in range(stats.n_actions)]
        score = [
            greedy[a] + self.bonus / math.sqrt(1.0 + stats.n[longest][a])
            for a in range(stats.n_actions)
        ]
        top = max(score[a] for a in allowed)
        action = _uniform([a for a in allowed if score[a] == top], rng)
        if greedy[action] < max(greedy[a] for a in allowed):
            return Decision(action, "explore")
        return Decision(action, "reward" if reward[action] > 0 else "penalty")


STRATEGIES[CountBasedExploration.name] = CountBasedExploration
