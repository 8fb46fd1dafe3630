"""Action selection (II-C, Fig. 2) and the other strategies, behind one interface.

A strategy sees the statistics of the current context for every history length that has one
(:class:`ContextStats`) and returns a :class:`Decision` with the action and the mode that chose
it: ``"explore"`` (an untried or random action), ``"reward"`` (the most rewarding action) or
``"penalty"`` (sampling by the least negative effect).  All randomness comes from the generator
passed in, so the same state and the same generator state give the same decision.

The statistics are small (a few history lengths times a few actions), so the strategies work
on plain Python lists: at this size that is several times faster than numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import NamedTuple, Protocol

import numpy as np


class Decision(NamedTuple):
    """The chosen action a(t) and how it was chosen."""

    action: int
    mode: str


class ContextStats(NamedTuple):
    """Counts of the current context c^h(t), one row per history length that has a context.

    ``n[i][a]`` is N(a, c^h(t)), ``reward[i][a]`` and ``penalty[i][a]`` the reward and penalty
    counts summed over s(t+1), for ``h = histories[i]``.  (A named tuple: one is made for
    every decision, and that is several times cheaper than a frozen dataclass.)
    """

    histories: tuple[int, ...]
    n: Sequence[Sequence[int]]
    reward: Sequence[Sequence[int]]
    penalty: Sequence[Sequence[int]]
    allowed: Sequence[bool]
    """Actions that are possible now (all True unless the world masks some)."""
    feedback: bool = True
    """False where no row has a reward or penalty count: the strategies may skip them."""

    @property
    def n_actions(self) -> int:
        return len(self.allowed)

    def p_reward(self) -> list[list[float]]:
        """sum_s p_reward^h(s | a, c^h(t)) per history length and action; 0 where N = 0."""
        return [
            [r / n if n else 0.0 for r, n in zip(rr, nn, strict=True)]
            for rr, nn in zip(self.reward, self.n, strict=True)
        ]

    def p_penalty(self) -> list[list[float]]:
        return [
            [p / n if n else 0.0 for p, n in zip(pp, nn, strict=True)]
            for pp, nn in zip(self.penalty, self.n, strict=True)
        ]

    def untried(self) -> list[bool]:
        """Actions with N(a, c^h(t)) = 0 for some h (the union over h of II-C)."""
        missing = [False] * self.n_actions
        for row in self.n:
            for a, n in enumerate(row):
                if n == 0:
                    missing[a] = True
        return missing


class Strategy(Protocol):
    """Chooses an action from the statistics of the current context."""

    name: str

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision: ...


def _uniform(candidates: Sequence[int], rng: np.random.Generator) -> int:
    if len(candidates) == 1:
        return candidates[0]
    # one uniform double per choice (cheaper than rng.integers; bias below 2**-50)
    return candidates[int(rng.random() * len(candidates))]


def _best(values: list[float], candidates: Sequence[int], rng: np.random.Generator) -> int:
    top = max(values[a] for a in candidates)
    return _uniform([a for a in candidates if values[a] == top], rng)


def _sample(weights: list[float], candidates: Sequence[int], rng: np.random.Generator) -> int:
    """Sample a candidate in proportion to its (positive) weight."""
    positive = [a for a in candidates if weights[a] > 0]
    x = float(rng.random()) * sum(weights[a] for a in positive)
    for a in positive:
        x -= weights[a]
        if x < 0:
            return a
    return positive[-1]  # rounding at the top end


def _explore_first(
    stats: ContextStats, allowed: Sequence[int], rng: np.random.Generator
) -> Decision | None:
    """The schema's first steps (Fig. 2): uniform where no history length has a context yet
    and among the untried actions while there are any (mode ``"explore"``); uniform where no
    context has feedback yet (r(a) = 0 and w(a) = 1 for every a: mode ``"penalty"``).  None
    past them."""
    if not stats.histories:
        return Decision(_uniform(allowed, rng), "explore")
    untried = _untried(stats.n, allowed)
    if untried:
        return Decision(_uniform(untried, rng), "explore")
    if not stats.feedback:
        return Decision(_uniform(allowed, rng), "penalty")
    return None


def _least_penalty(
    weights: list[float], allowed: Sequence[int], rng: np.random.Generator
) -> Decision:
    """The schema's last step: sample by the weights w(a) = 1 - p(penalty); uniform where
    every allowed weight is 0 (mode ``"penalty"`` either way)."""
    if max(weights[a] for a in allowed) <= 0:
        return Decision(_uniform(allowed, rng), "penalty")
    return Decision(_sample(weights, allowed, rng), "penalty")


def _allowed(stats: ContextStats) -> tuple[int, ...]:
    """The allowed actions, in order."""
    return _candidates(tuple(stats.allowed))


@lru_cache(maxsize=256)
def _candidates(allowed: tuple[bool, ...]) -> tuple[int, ...]:
    # masks repeat (the same few for a whole run): each is worked out once
    return tuple(a for a, ok in enumerate(allowed) if ok)


def _untried(n: Sequence[Sequence[int]], allowed: Sequence[int]) -> list[int]:
    """Allowed actions with N(a, c^h) = 0 for some h."""
    gaps = [row for row in n if 0 in row]  # usually none, or the longest history's alone
    if not gaps:
        return []
    for row in gaps:
        if not any(row):  # a context never met: every action is untried
            return list(allowed)
    if len(gaps) == 1:
        row = gaps[0]
        return [a for a in allowed if not row[a]]
    if len(gaps) == 2:
        one, two = gaps
        return [a for a in allowed if not (one[a] and two[a])]
    zeros = {a for row in gaps for a, count in enumerate(row) if not count}
    return [a for a in allowed if a in zeros]


class DecisionSchema:
    """The decision schema of Fig. 2 and section II-C, exactly.

    1. Untried actions, ``U = union_h {a | N(a, c^h(t)) = 0}``: one of them, uniformly.
    2. Else ``r(a) = max_h sum_s p_reward^h(s | a, c^h(t))``; if some ``r(a) > 0``, the action
       with the largest ``r``, ties at random (mode ``"reward"``).
    3. Else sample ``a`` in proportion to ``w(a) = max_h (1 - sum_s p_penalty^h)``; an action
       whose weight is 0 (a definite punishment) is never chosen; if every weight is 0, uniform
       (mode ``"penalty"``).
    Where no history length has a context yet (the start of an episode), the choice is uniform
    and its mode is ``"explore"``.
    """

    name = "schema"

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = _allowed(stats)
        if (first := _explore_first(stats, allowed, rng)) is not None:
            return first
        if any(map(any, stats.reward)):  # else r(a) = 0 for every a
            reward = [max(col) for col in zip(*stats.p_reward(), strict=True)]
            if max(reward[a] for a in allowed) > 0:
                return Decision(_best(reward, allowed, rng), "reward")
        if not any(map(any, stats.penalty)):
            # every weight 1 - 0: sampling by weight is the uniform choice, draw for draw
            return Decision(_uniform(allowed, rng), "penalty")
        weights = [1.0 - min(col) for col in zip(*stats.p_penalty(), strict=True)]
        return _least_penalty(weights, allowed, rng)


class HierarchicalReward:
    """Maximise p^h for the longest history first (III-A-3: "maximize p^3, p^2 or p^1").

    For h from the longest to the shortest history length that has a context: if some action
    has a positive reward probability at that h, take the best (ties at random, mode
    ``"reward"``).  If no history length has seen a reward in the current context, choose
    uniformly (mode ``"explore"``).  This is the strategy the paper switches to for object
    following; it does not try untried actions first.
    """

    name = "hierarchical"

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = _allowed(stats)
        if stats.feedback:
            p_reward = stats.p_reward()
            order = sorted(range(len(stats.histories)), key=lambda i: -stats.histories[i])
            for i in order:
                row = p_reward[i]
                if any(row[a] > 0 for a in allowed):
                    return Decision(_best(row, allowed, rng), "reward")
        return Decision(_uniform(allowed, rng), "explore")


class RandomExploration:
    """Uniformly random actions (the exploration phase of III-A-1)."""

    name = "random"

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        return Decision(_uniform(_allowed(stats), rng), "explore")


def shrunk_estimates(stats: ContextStats, prior: float) -> tuple[list[float], list[float]]:
    """The reward and penalty probability of every action, shrunk over the history lengths:
    from 0, shortest h first, ``r^h = (N_r^h + k r^{h-1}) / (N^h + k)`` with ``k = prior``
    (likewise for penalties), so a long context with few counts leans on the shorter ones."""
    order = sorted(range(len(stats.histories)), key=lambda i: stats.histories[i])
    k = prior
    reward = [0.0] * stats.n_actions
    penalty = [0.0] * stats.n_actions
    for a in range(stats.n_actions):
        r = p = 0.0
        for i in order:
            n = stats.n[i][a]
            r = (stats.reward[i][a] + k * r) / (n + k)
            p = (stats.penalty[i][a] + k * p) / (n + k)
        reward[a], penalty[a] = r, p
    return reward, penalty


class MixtureSchema:
    """The decision schema of Fig. 2 with the mixture over history lengths in place of max_h.

    Steps 1 (untried actions first, the union over h) and the modes are the schema's. Steps 2
    and 3 use, instead of the maximum over h of each history length's own ratio, one estimate
    per action mixed over every history length by hierarchical shrinkage (the model's
    :meth:`~sct_model.SMCModel.p_mixture`, applied to the feedback): from 0 at the root,
    shortest history first, ``r^h(a) = (N_reward(a, c^h) + k r^{h-1}(a)) / (N(a, c^h) + k)``,
    likewise the penalty; ``k`` is ``prior``. The action with the largest ``r`` if one is
    positive (mode ``"reward"``), else sampling by ``w(a) = 1 - p(a)`` (mode ``"penalty"``).
    A context seen often speaks for itself; a rare long one no longer outvotes the others with
    one lucky reward, as it can under max_h.
    """

    name = "mixture"

    def __init__(self, prior: float = 2.0) -> None:
        if not prior > 0:
            raise ValueError(f"prior {prior!r}; allowed: a number > 0")
        self.prior = float(prior)
        if self.prior != 2.0:
            self.name = f"mixture:prior={self.prior:g}"

    def estimates(self, stats: ContextStats) -> tuple[list[float], list[float]]:
        """The mixed reward and penalty probability of every action."""
        return shrunk_estimates(stats, self.prior)

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = _allowed(stats)
        if (first := _explore_first(stats, allowed, rng)) is not None:
            return first
        reward, penalty = self.estimates(stats)
        if max(reward[a] for a in allowed) > 0:
            return Decision(_best(reward, allowed, rng), "reward")
        return _least_penalty([1.0 - p for p in penalty], allowed, rng)


STRATEGIES: dict[str, Callable[..., Strategy]] = {
    DecisionSchema.name: DecisionSchema,
    HierarchicalReward.name: HierarchicalReward,
    RandomExploration.name: RandomExploration,
    MixtureSchema.name: MixtureSchema,
}


def strategy(name: str) -> Strategy:
    """The strategy registered under ``name``; ValueError listing the names otherwise.

    ``name:key=value,...`` builds the strategy registered as ``name`` with those settings
    (numbers), as the baselines of :mod:`sct_model.baselines` name themselves."""
    base, _, params = name.partition(":")
    factory = STRATEGIES.get(base)
    if factory is None:
        raise ValueError(
            f"unknown strategy {base!r}; allowed: {', '.join(sorted(STRATEGIES))}"
        ) from None
    if not params:
        return factory()
    kwargs: dict[str, float] = {}
    for item in params.split(","):
        key, eq, value = item.partition("=")
        try:
            if not eq or not key.isidentifier():
                raise ValueError
            kwargs[key] = float(value)
        except ValueError:
            raise ValueError(
                f"strategy {name!r}: {item!r} is not key=number; write name:key=number,..."
            ) from None
    try:
        return factory(**kwargs)
    except TypeError:
        raise ValueError(f"strategy {name!r}: {base!r} takes no such setting") from None
