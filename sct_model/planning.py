"""A planner on the learnt contingencies: prioritised sweeping over the SMC counts.

:class:`ContingencyPlanner` (strategy ``planner``) acts by planning on what the model has
learnt instead of learning values from rewards alone. Its states are the contexts
c^h(t) of the model (``h``, default 2), with ``arm=1`` refined by the action mask of the
observation (``ContextStats.allowed``: in the pusher a one-to-one code of the arm state, which
the context does not hold). Per state x and action a it keeps the contingency counts: N(a, x),
N(x' | a, x) (the next state x' is s(t+1) shifted into the context, with the next mask: a
count of x' is a count of s(t+1), N(s' | a, c^h), the SMC of eq. 1, split by the mask) and
the value system's reward and penalty attached to (a, x), summed. With ``arm=0`` these are
the model's own counts of h, step for step (a test checks it).

The values are those of the learnt MDP, smoothed by ``prior`` pseudo-counts k that lead to an
unknown outcome of value ``optimism`` (v0)::

    Q(x, a) = (R(a, x) + k v0 + gamma * sum_x' N(x' | a, x) V(x')) / (N(a, x) + k)
    V(x)    = max over the actions allowed in x of Q(x, a)

with R the rewards less the penalties, Q(x, a) = v0 for an untried action and V(x) = v0 for a
state never met. :class:`ContingencyMDP` holds the counts and values. After each step it backs
up the (x, a) just counted and then at most ``sweeps`` more, in the order of prioritised
sweeping (Moore & Atkeson 1993): a change of V(x) puts each predecessor (x_p, a_p) on a queue
with priority ``N(x | a_p, x_p) / N(a_p, x_p) * |change|``; entries below ``theta`` are
dropped. So a step costs a bounded number of backups, and with enough of them the values are
the fixed point of the equations above (:meth:`ContingencyMDP.solve` iterates them to
convergence; the tests check both against exact value iteration).

Decisions: epsilon-greedy (mode ``"explore"`` for a random one), else the action with the
largest Q(x, a) among the allowed, ties at random; mode ``"explore"`` if it is untried in x,
``"reward"`` if its value is positive, else ``"penalty"``. Like the baselines of
:mod:`sct_model.baselines`, the fold calls :meth:`ContingencyPlanner.learn` before every
decision with the run's running reward total; the counts change there and in
:meth:`~ContingencyPlanner.choose`, only from the events, so ``sct replay --verify`` recomputes
every decision, and :meth:`~ContingencyPlanner.state` / ``load_state`` carry the whole planner
in a fold's snapshot. Pure (standard library and numpy); randomness only from the generator
passed in.
"""

from __future__ import annotations

import heapq
from typing import Any

import numpy as np

from sct_model.checks import history_length, setting
from sct_model.selection import STRATEGIES, ContextStats, Decision

__all__ = ["ContingencyMDP", "ContingencyPlanner"]


def _uniform(candidates: list[int], rng: np.random.Generator) -> int:
    if len(candidates) == 1:
        return candidates[0]
    return candidates[int(rng.random() * len(candidates))]


class ContingencyMDP:
    """The learnt MDP on states x (ints) and its values (module docstring).

    ``allowed[x]`` is a bit mask of the actions seen possible in x (bit a for action a; 0:
    none seen yet, then every action counts); the maximum of V(x) runs over those. Every
    container keeps insertion order, so a copy made through :meth:`state` /
    :meth:`load_state` sweeps in the same order as the original."""

    def __init__(
        self,
        n_actions: int,
        *,
        gamma: float = 0.9,
        prior: float = 1.0,
        optimism: float = 0.0,
        theta: float = 1e-4,
    ) -> None:
        self.n_actions = n_actions
        self.gamma = gamma
        self.prior = prior
        self.optimism = optimism
        self.theta = theta
        self.n: dict[int, list[int]] = {}
        self.reward: dict[int, list[float]] = {}
        self.succ: dict[tuple[int, int], dict[int, int]] = {}
        self.pred: dict[int, dict[tuple[int, int], None]] = {}
        self.q: dict[int, list[float]] = {}
        self.v: dict[int, float] = {}
        self.allowed: dict[int, int] = {}
        self._queue: list[tuple[float, int, int, int]] = []
        self._seq = 0
        self._acts: dict[int, list[int]] = {}  # the actions of each mask, worked out once

    # -- the model ------------------------------------------------------------------------
    def _state(self, x: int) -> list[float]:
        row = self.q.get(x)
        if row is None:
            self.n[x] = [0] * self.n_actions
            self.reward[x] = [0.0] * self.n_actions
            row = self.q[x] = [self.optimism] * self.n_actions
            self.v[x] = self.optimism
            self.allowed[x] = 0  # none seen yet: V(x) runs over every action
        return row

    def allow(self, x: int, mask: int) -> None:
        """Actions ``mask`` (bits) are possible in x: the union of what was seen there."""
        self._state(x)
        old = self.allowed[x]
        new = old | mask
        if new != old:
            self.allowed[x] = new
            self._revalue(x)

    def observe(self, x: int, a: int, r: float, x_next: int) -> None:
        """Count the step (x, a) -> x_next with reward r, back up (x, a), queue the change."""
        self._state(x)
        self._state(x_next)
        self.n[x][a] += 1
        self.reward[x][a] += r
        out = self.succ.setdefault((x, a), {})
        out[x_next] = out.get(x_next, 0) + 1
        self.pred.setdefault(x_next, {})[(x, a)] = None
        self.q[x][a] = self.backup(x, a)
        self._revalue(x)

    # -- values ---------------------------------------------------------------------------
    def backup(self, x: int, a: int) -> float:
        """The right-hand side of Q(x, a) from the current V."""
        n = self.n[x][a]
        if n == 0:
            return self.optimism
        v = self.v
        future = sum(c * v[y] for y, c in self.succ[(x, a)].items())
        k = self.prior
        return (self.reward[x][a] + k * self.optimism + self.gamma * future) / (n + k)

    def value(self, x: int) -> float:
        """V(x): the largest Q(x, a) over the actions allowed in x (v0 for a state not met)."""
        row = self.q.get(x)
        if row is None:
            return self.optimism
        acts = self._acts.get(self.allowed[x])
        if acts is None:
            bits = self.allowed[x] or (1 << self.n_actions) - 1
            acts = self._acts[self.allowed[x]] = [a for a in range(self.n_actions) if bits >> a & 1]
        return max([row[a] for a in acts])

    def _revalue(self, x: int) -> None:
        new = self.value(x)
        change = abs(new - self.v[x])
        self.v[x] = new
        if change <= self.theta or not self.gamma:  # gamma 0: no backup reads V
            return
        for p, a in self.pred.get(x, ()):
            priority = change * self.succ[(p, a)][x] / self.n[p][a]
            if priority > self.theta:
                self._seq += 1
                heapq.heappush(self._queue, (-priority, self._seq, p, a))

    def sweep(self, budget: int) -> int:
        """At most ``budget`` backups from the queue, highest priority first; how many."""
        done = 0
        queue = self._queue
        while queue and done < budget:
            _, _, x, a = heapq.heappop(queue)
            self.q[x][a] = self.backup(x, a)
            self._revalue(x)
            done += 1
        return done

    def solve(self, tol: float = 1e-12, max_iter: int = 100_000) -> int:
        """Value iteration over every known (x, a) until no value moves by more than ``tol``
        (the queue is then empty); the number of passes."""
        for it in range(1, max_iter + 1):
            delta = 0.0
            for x, row in self.q.items():
                for a in range(self.n_actions):
                    new = self.backup(x, a)
                    delta = max(delta, abs(new - row[a]))
                    row[a] = new
                self.v[x] = self.value(x)
            if delta <= tol:
                self._queue.clear()
                return it
        raise RuntimeError(f"value iteration did not converge in {max_iter} passes")

    # -- snapshots ------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {
            "states": [
                [x, self.n[x], self.reward[x], self.q[x], self.v[x], self.allowed[x]]
                for x in self.q
            ],
            "succ": [[x, a, list(map(list, out.items()))] for (x, a), out in self.succ.items()],
            "pred": [[y, [list(k) for k in ks]] for y, ks in self.pred.items()],
            "queue": [list(e) for e in self._queue],
            "seq": self._seq,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.n, self.reward, self.q, self.v, self.allowed = {}, {}, {}, {}, {}
        for x, n, r, q, v, bits in state["states"]:
            x = int(x)
            self.n[x] = [int(c) for c in n]
            self.reward[x] = [float(c) for c in r]
            self.q[x] = [float(c) for c in q]
            self.v[x] = float(v)
            self.allowed[x] = int(bits)
        self.succ = {
            (int(x), int(a)): {int(y): int(c) for y, c in out} for x, a, out in state["succ"]
        }
        self.pred = {int(y): {(int(p), int(a)): None for p, a in ks} for y, ks in state["pred"]}
        self._queue = [(float(p), int(s), int(x), int(a)) for p, s, x, a in state["queue"]]
        self._seq = int(state["seq"])


class ContingencyPlanner:
    """Prioritised sweeping on the contingency counts of c^h (and the mask); module docstring.

    Settings (all in the name, so a run event rebuilds it): ``arm`` (1: states refined by the
    action mask), ``epsilon``, ``gamma``, ``h``, ``optimism`` (v0, the value of the untried),
    ``prior`` (k) and ``sweeps`` (backups per step beyond the step's own)."""

    def __init__(
        self,
        arm: float = 1,
        epsilon: float = 0.0,
        gamma: float = 0.9,
        h: float = 2,
        optimism: float = 0.0,
        prior: float = 1.0,
        sweeps: float = 20,
    ) -> None:
        if arm not in (0, 1):
            raise ValueError(f"arm {arm!r}; allowed: 0 or 1")
        if sweeps != int(sweeps) or not 0 <= sweeps <= 100_000:
            raise ValueError(f"sweeps {sweeps!r}; allowed: an integer in [0, 100000]")
        self.arm = bool(arm)
        self.epsilon = setting("epsilon", epsilon, 0.0, 1.0)
        self.gamma = setting("gamma", gamma, 0.0, 0.999)
        self.h = history_length(h)
        self.optimism = setting("optimism", optimism, -100.0, 100.0)
        self.prior = setting("prior", prior, 0.0, 1000.0)
        self.sweeps = int(sweeps)
        self.name = (
            f"planner:arm={int(self.arm)},epsilon={self.epsilon:g},gamma={self.gamma:g},"
            f"h={self.h},optimism={self.optimism:g},prior={self.prior:g},sweeps={self.sweeps}"
        )
        self.mdp: ContingencyMDP | None = None
        self._prev: tuple[int, int] | None = None  # (state, action) of the last decision
        self._total = 0
        self._reward = 0.0
        self._episode = -1
        self._current: int | None = None

    def _model(self, n_actions: int) -> ContingencyMDP:
        if self.mdp is None:
            self.mdp = ContingencyMDP(
                n_actions, gamma=self.gamma, prior=self.prior, optimism=self.optimism
            )
        return self.mdp

    def learn(self, model: Any, total: int, episode: int) -> None:
        """Before a decision: the reward since the last one, the current context."""
        self._reward = float(total - self._total)
        self._total = total
        if episode != self._episode:
            self._episode, self._prev = episode, None
        self._current = model.context(self.h) if self.h in model.histories else None

    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        allowed = [a for a, ok in enumerate(stats.allowed) if ok]
        ctx = self._current
        if ctx is None:
            self._prev = None
            return Decision(_uniform(allowed, rng), "explore")
        n_actions = stats.n_actions
        mdp = self._model(n_actions)
        bits = sum(1 << a for a in allowed)
        x = (ctx << n_actions | bits) if self.arm else ctx
        if self._prev is not None:
            px, pa = self._prev
            mdp.observe(px, pa, self._reward, x)
        mdp.allow(x, bits)
        mdp.sweep(self.sweeps)
        if float(rng.random()) < self.epsilon:
            action, mode = _uniform(allowed, rng), "explore"
        else:
            row = mdp.q[x]
            top = max(row[a] for a in allowed)
            action = _uniform([a for a in allowed if row[a] == top], rng)
            untried = mdp.n[x][action] == 0
            mode = "explore" if untried else "reward" if top > 0 else "penalty"
        self._prev = (x, action)
        return Decision(action, mode)

    def state(self) -> dict[str, Any]:
        """What this strategy has learnt, as JSON values (for a fold's snapshot)."""
        return {
            "mdp": None if self.mdp is None else self.mdp.state(),
            "n_actions": None if self.mdp is None else self.mdp.n_actions,
            "prev": None if self._prev is None else list(self._prev),
            "total": self._total,
            "reward": self._reward,
            "episode": self._episode,
            "current": self._current,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Take what :meth:`state` gave."""
        self.mdp = None
        if state["mdp"] is not None:
            self._model(int(state["n_actions"])).load_state(state["mdp"])
        prev = state["prev"]
        self._prev = None if prev is None else (int(prev[0]), int(prev[1]))
        self._total = int(state["total"])
        self._reward = float(state["reward"])
        self._episode = int(state["episode"])
        current = state["current"]
        self._current = None if current is None else int(current)


STRATEGIES["planner"] = ContingencyPlanner
