"""Baseline strategies: tabular Q-learning, SARSA and a UCB bandit per context.

They decide through the same :class:`~sct_model.selection.Strategy` interface as the decision
schema, on the model's own context c^h(t) (``h``, default 2), so their runs are logged like
any other and ``sct replay --verify`` recomputes their decisions from the log:

* :class:`UCBBandit` is a pure function of the counts of the current context at ``h``:
  untried actions first, then the largest ``(N_reward - N_penalty) / N(a, c^h)
  + c * sqrt(ln N(c^h) / N(a, c^h))`` (UCB1), ties at random.
* :class:`QLearning` and :class:`SARSA` keep a table Q(c^h, a) that they learn from the
  model as the fold builds it: before every decision the fold calls :meth:`learn` with the
  model and the run's running reward total (rewards minus penalties; the reward of the step
  just completed is their difference), the one place their table changes, so a fold of the
  same events (the live agent, ``sct replay --verify``) learns the same table. Epsilon-greedy
  (ties at random); Q-learning's target is ``r + gamma * max_a Q(c', a)`` over the actions
  allowed now, SARSA's ``r + gamma * Q(c', a')`` with the action just chosen. A new episode
  starts without a previous step. With ``arm=1`` their states are (c^h, the action mask of
  the observation), which in the pusher is the arm state the context lacks. Their table and
  the step in progress are part of a fold's snapshot (:meth:`_TabularTD.state` /
  :meth:`_TabularTD.load_state`), so a service restored from one decides as a fold of the
  whole log does.

Names carry the settings (``qlearning:alpha=0.2,epsilon=0.1,gamma=0.9,h=2``), so the name
in a run event rebuilds the very strategy: :func:`sct_model.selection.strategy` parses them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sct_model.checks import history_length, setting
from sct_model.selection import STRATEGIES, ContextStats, Decision

__all__ = ["SARSA", "QLearning", "UCBBandit"]


def _uniform(candidates: list[int], rng: np.random.Generator) -> int:
    if len(candidates) == 1:
        return candidates[0]
    return candidates[int(rng.random() * len(candidates))]


def _row(stats: ContextStats, h: int) -> int | None:
    """The row of ``stats`` for history length ``h`` (None: no context at h yet)."""
    try:
        return stats.histories.index(h)
    except ValueError:
        return None


class UCBBandit:
    """UCB1 per context c^h (module docstring); uniform where c^h does not exist yet."""

    def __init__(self, c: float = 0.5, h: float = 2) -> None:
        self.c = setting("c", c, 0.0, 100.0)
        self.h = history_length(h)
        self.name = f"ucb:c={self.c:g},h={self.h}"

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = [a for a, ok in enumerate(stats.allowed) if ok]
        i = _row(stats, self.h)
        if i is None:
            return Decision(_uniform(allowed, rng), "explore")
        n = stats.n[i]
        untried = [a for a in allowed if n[a] == 0]
        if untried:
            return Decision(_uniform(untried, rng), "explore")
        log_total = math.log(sum(n[a] for a in allowed))
        mean = [(stats.reward[i][a] - stats.penalty[i][a]) / n[a] if n[a] else 0.0 for a in allowed]
        score = [
            m + self.c * math.sqrt(log_total / n[a]) for m, a in zip(mean, allowed, strict=True)
        ]
        top = max(score)
        action = _uniform([a for a, s in zip(allowed, score, strict=True) if s == top], rng)
        best_mean = max(mean)
        greedy = mean[allowed.index(action)] == best_mean
        return Decision(action, ("reward" if best_mean > 0 else "penalty") if greedy else "explore")


class _TabularTD:
    """Q(c^h, a), epsilon-greedy; the update is the subclass's (module docstring)."""

    kind = ""

    def __init__(
        self,
        alpha: float = 0.2,
        epsilon: float = 0.1,
        gamma: float = 0.9,
        h: float = 2,
        arm: float = 0,
    ) -> None:
        self.alpha = setting("alpha", alpha, 0.0, 1.0)
        self.epsilon = setting("epsilon", epsilon, 0.0, 1.0)
        self.gamma = setting("gamma", gamma, 0.0, 1.0)
        self.h = history_length(h)
        if arm not in (0, 1):
            raise ValueError(f"arm {arm!r}; allowed: 0 or 1")
        self.arm = bool(arm)
        """The table's states are (c^h, the action mask): in the pusher the arm state."""
        self.name = (
            f"{self.kind}:alpha={self.alpha:g},epsilon={self.epsilon:g},"
            f"gamma={self.gamma:g},h={self.h}" + (",arm=1" if self.arm else "")
        )
        self.q: dict[int, list[float]] = {}
        self._prev: tuple[int, int] | None = None  # (context, action) of the last decision
        self._total = 0
        self._reward = 0.0  # of the step just completed
        self._episode = -1
        self._current: int | None = None

    def state(self) -> dict[str, Any]:
        """What this strategy has learnt, as JSON values (for a fold's snapshot)."""
        return {
            "q": [[ctx, row] for ctx, row in self.q.items()],
            "prev": None if self._prev is None else list(self._prev),
            "total": self._total,
            "reward": self._reward,
            "episode": self._episode,
            "current": self._current,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Take what :meth:`state` gave (the table keeps its order: ties stay ties)."""
        self.q = {int(ctx): [float(v) for v in row] for ctx, row in state["q"]}
        prev = state["prev"]
        self._prev = None if prev is None else (int(prev[0]), int(prev[1]))
        self._total = int(state["total"])
        self._reward = float(state["reward"])
        self._episode = int(state["episode"])
        current = state["current"]
        self._current = None if current is None else int(current)

    def _values(self, ctx: int, n_actions: int) -> list[float]:
        row = self.q.get(ctx)
        if row is None:
            row = self.q[ctx] = [0.0] * n_actions
        return row

    def learn(self, model: Any, total: int, episode: int) -> None:
        """Before a decision: the reward since the last one, the current context."""
        self._reward = float(total - self._total)
        self._total = total
        if episode != self._episode:
            self._episode, self._prev = episode, None
        self._current = model.context(self.h) if self.h in model.histories else None

    def _target(self, row: list[float], allowed: list[int], action: int) -> float:
        raise NotImplementedError

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = [a for a, ok in enumerate(stats.allowed) if ok]
        ctx = self._current
        if ctx is None:
            self._prev = None
            return Decision(_uniform(allowed, rng), "explore")
        if self.arm:  # the mask's bits below the context code: one state per arm state
            ctx = ctx << stats.n_actions | sum(1 << a for a in allowed)
        row = self._values(ctx, stats.n_actions)
        if float(rng.random()) < self.epsilon:
            action, mode = _uniform(allowed, rng), "explore"
        else:
            top = max(row[a] for a in allowed)
            action = _uniform([a for a in allowed if row[a] == top], rng)
            mode = "reward" if top > 0 else "penalty"
        if self._prev is not None:
            pc, pa = self._prev
            prow = self.q[pc]
            prow[pa] += self.alpha * (
                self._reward + self.gamma * self._target(row, allowed, action) - prow[pa]
            )
        self._prev = (ctx, action)
        return Decision(action, mode)


class QLearning(_TabularTD):
    """Tabular Q-learning on c^h (module docstring)."""

    kind = "qlearning"

    def _target(self, row: list[float], allowed: list[int], action: int) -> float:
        return max(row[a] for a in allowed)


class SARSA(_TabularTD):
    """Tabular SARSA on c^h (module docstring)."""

    kind = "sarsa"

    def _target(self, row: list[float], allowed: list[int], action: int) -> float:
        return row[action]


STRATEGIES["ucb"] = UCBBandit
STRATEGIES[QLearning.kind] = QLearning
STRATEGIES[SARSA.kind] = SARSA
