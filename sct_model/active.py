"""Active perception (issue 25): act so that the next reading tells the objects apart.

:class:`ActivePerception` keeps a belief over the object in front, the swap filter of
:mod:`sct_model.belief` (``BeliefConfig(method="bayes")``: the same code, so with the same
``hazard``, ``epsilon`` and ``h`` it equals the model's own ``bayes`` belief at h), and chooses
the action whose predicted next reading most reduces that belief's expected entropy.

**Where the predictions come from.** A strategy decides from :class:`ContextStats`, the counts
of the union; the per-object SMC sets are the model's. Like the learning baselines
(:mod:`sct_model.baselines`), this strategy has a ``learn(model, total, episode)`` method, which
the fold calls before every decision with the model (:meth:`sct_model.fold.AgentState.decide`):
there it reads :meth:`~sct_model.model.SMCModel.object_predictions`, p_o^h(s' | a, c^h(t)) of
every object, action and reading, and keeps them; at the next decision it integrates the
reading that came, ``p_o^h(s(t+1) | a(t), c^h(t))`` from those kept predictions (so read before
the step was counted, as the model's belief reads it). No other interface changes: the state
is the belief and the kept predictions (:meth:`state` / :meth:`load_state`, a fold's snapshot),
and a fold of the same events (the live agent, ``sct replay --verify``, whatever belief the
fold itself keeps) computes the same decisions.

**The choice (depth 1).** With b the belief after the latest reading, K objects and hazard H:
the belief before the next reading ``pi = (1 - H) b + H / (K - 1) (1 - b)``; per object the
filter's likelihood of reading s' after action a, ``l_o(a, s') = epsilon + p_o(s' | a)``, and
its predicted reading ``q_o(s' | a) = l_o(a, s') / sum_s l_o(a, s)``; the reading expected
``q(s' | a) = sum_o pi(o) q_o(s' | a)``; the belief it would leave
``b'(o | a, s') ∝ pi(o) l_o(a, s')``; and the expected entropy
``E(a) = sum_s' q(s' | a) H(b'(. | a, s'))`` (bits). The action with the smallest E is taken
(ties at random), mode ``"explore"``. ``depth=2`` looks one step further and adds the
entropy expected after the second reading, ``E(a) + sum_s' q(s' | a) min_a2 E(a2 | b'(. | a, s'),
c^h(t+1))``, the second step's predictions read in the context that (a, s') would lead to
(every action tried there by every object a candidate: the mask of the next step is not known
yet; none: the belief's entropy after the swap prior). The sum, not the second entropy alone:
with a hazard the latter prefers to learn late (an early reading's news fades by the second
step), and a latency wants it early.

**Only actions every object has tried here.** Where N_o(a, c^h) = 0 the belief treats the
reading as one object o predicted nothing (the floor epsilon), whatever the reading, so such an
action would seem informative and only push the belief away from o. Candidates are the allowed
actions that every object has been seen to take in this context.

**When it leaves the choice to the schema.** Where the belief is sure (its largest value at
least ``sure``, 0.95 by default: Fig. 5's "decisive" belief), where fewer than two objects are
known, where c^h(t) does not exist yet, or where no allowed action has been tried by every
object, the decision is the decision schema's (Fig. 2, with its mode), so the agent acts for
reward once it knows what is in front, and explores as the paper's agent does where its SMC
sets have nothing to say.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from sct_model.belief import Belief, BeliefConfig, check_hazard
from sct_model.checks import history_length, setting
from sct_model.selection import STRATEGIES, ContextStats, Decision, DecisionSchema

__all__ = ["ActivePerception", "expected_entropy", "information_gain", "swap_prior"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

TIE = 1e-12
"""Expected entropies closer than this are a tie (bits)."""


def _entropy(p: FloatArray) -> FloatArray:
    """Entropy in bits along the last axis (0 log 0 = 0)."""
    logs = np.log2(p, out=np.zeros_like(p), where=p > 0)
    out: FloatArray = -np.sum(p * logs, axis=-1)
    return out


def swap_prior(belief: FloatArray, hazard: float) -> FloatArray:
    """The belief before the next reading: the object may be swapped for any other."""
    k = len(belief)
    if k < 2 or not hazard:
        return belief
    return (1.0 - hazard) * belief + hazard / (k - 1) * (np.sum(belief) - belief)


def expected_entropy(
    belief: FloatArray, predictions: FloatArray, hazard: float, epsilon: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per action a: the expected entropy E(a) of the belief after the next reading (bits,
    module docstring), and, per (a, s'), the reading's probability q(s' | a) and the belief it
    would leave, ``post[a, s', o]``. ``belief[o]`` the belief now, ``predictions[o, a, s']``
    the objects' SMC predictions p_o(s' | a)."""
    prior = swap_prior(np.asarray(belief, dtype=np.float64), hazard)
    lik = epsilon + predictions  # [o, a, s]
    q_o = lik / np.sum(lik, axis=2, keepdims=True)
    q = np.einsum("o,oas->as", prior, q_o)
    joint = prior[:, None, None] * lik  # [o, a, s]
    post = np.moveaxis(joint / np.sum(joint, axis=0, keepdims=True), 0, -1)  # [a, s, o]
    return np.sum(q * _entropy(post), axis=1), q, post


class ActivePerception:
    """The action whose next reading most reduces the belief's expected entropy (module
    docstring); the decision schema where the belief is sure or nothing can be predicted."""

    kind = "active"

    def __init__(
        self,
        depth: float = 1,
        hazard: float = 0.1,
        epsilon: float = 0.01,
        h: float = 1,
        sure: float = 0.95,
    ) -> None:
        if depth not in (1, 2):
            raise ValueError(f"depth {depth!r}; allowed: 1 or 2 (steps looked ahead)")
        self.depth = int(depth)
        self.hazard = check_hazard(hazard)
        self.epsilon = setting("epsilon", epsilon, 0.0, 1.0, low_open=True)
        self.h = history_length(h)
        self.sure = setting("sure", sure, 0.0, 1.0, low_open=True)
        self.name = (
            f"{self.kind}:depth={self.depth},epsilon={self.epsilon!r},h={self.h},"
            f"hazard={self.hazard!r},sure={self.sure!r}"
        )
        self.config = BeliefConfig("bayes", epsilon=self.epsilon, hazard=self.hazard)
        self.belief = Belief(self.config, 1)
        self._schema = DecisionSchema()
        self._episode = -1
        self._made: tuple[int, int] | None = None  # (episode, t) of the kept predictions
        self._pred: FloatArray | None = None
        self._seen: BoolArray | None = None
        self._scores: FloatArray | None = None  # expected entropy per action, if active now

    # -- the belief, step by step ----------------------------------------------------------
    def learn(self, model: Any, total: int, episode: int) -> None:
        """Before a decision: integrate the reading that came (with the predictions kept at
        the last decision), then read the predictions of the current context."""
        del total  # the reward total: not this strategy's business
        if episode != self._episode:
            self._episode, self._made = episode, None
            self.belief.reset()
        labels = model.object_labels
        for label in labels:
            self.belief.add_object(label)
        last = model.last_step()
        if self._pred is not None and self._made == (episode, model.t - 1) and last is not None:
            a, s = last
            known = self._pred[:, a, s].tolist()
            self.belief.observe(0, known + [0.0] * (len(labels) - len(known)))
        self._made = self._pred = self._seen = self._scores = None
        if not labels or self.h not in model.histories:
            return
        got = model.object_predictions(self.h)
        if got is None:
            return
        self._pred, self._seen = got
        self._made = (episode, model.t)
        b = self.values(labels)
        if len(labels) < 2 or max(b) >= self.sure:
            return
        scores, q, post = expected_entropy(b, self._pred, self.hazard, self.epsilon)
        if self.depth == 2:
            scores = scores + self._lookahead(model, q, post)
        self._scores = scores

    def _lookahead(self, model: Any, q: FloatArray, post: FloatArray) -> FloatArray:
        """E_2(a): the reading of a, then the best second action in the context it gives."""
        n_actions, n_sensors = q.shape
        out = np.zeros(n_actions, dtype=np.float64)
        for a in range(n_actions):
            for s in range(n_sensors):
                if q[a, s] <= 0:
                    continue
                nxt = model.object_predictions(self.h, (a, s))
                belief = post[a, s]
                pred, seen = nxt
                usable = np.all(seen, axis=0)
                if usable.any():
                    second, _, _ = expected_entropy(belief, pred, self.hazard, self.epsilon)
                    value = float(np.min(second[usable]))
                else:  # nothing predicted there: the belief keeps its entropy, swaps aside
                    value = float(_entropy(swap_prior(belief, self.hazard)))
                out[a] += q[a, s] * value
        return out

    def values(self, labels: tuple[str, ...] | None = None) -> FloatArray:
        """The belief over the objects (in the model's order of its labels)."""
        got = self.belief.values(0)
        order = labels if labels is not None else tuple(self.belief.objects)
        return np.array([got.get(label, 0.0) for label in order], dtype=np.float64)

    # -- the decision ------------------------------------------------------------------------
    def choose(self, stats: ContextStats, rng: np.random.Generator) -> Decision:
        scores, seen = self._scores, self._seen
        if scores is None or seen is None:
            return self._schema.choose(stats, rng)
        everyone = np.all(seen, axis=0).tolist()
        candidates = [a for a, ok in enumerate(stats.allowed) if ok and everyone[a]]
        if not candidates:
            return self._schema.choose(stats, rng)
        best = min(float(scores[a]) for a in candidates)
        ties = [a for a in candidates if float(scores[a]) <= best + TIE]
        action = ties[0] if len(ties) == 1 else ties[int(rng.random() * len(ties))]
        return Decision(action, "explore")

    # -- a fold's snapshot -------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The belief and the kept predictions, as JSON values."""
        return {
            "episode": self._episode,
            "belief": self.belief.state(),
            "made": None if self._made is None else list(self._made),
            "pred": None if self._pred is None else self._pred.tolist(),
            "seen": None if self._seen is None else self._seen.tolist(),
            "scores": None if self._scores is None else self._scores.tolist(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Take what :meth:`state` gave."""
        self._episode = int(state["episode"])
        self.belief = Belief(self.config, 1)
        self.belief.load_state(state["belief"])
        made = state["made"]
        self._made = None if made is None else (int(made[0]), int(made[1]))
        self._pred = None if state["pred"] is None else np.array(state["pred"], dtype=np.float64)
        self._seen = None if state["seen"] is None else np.array(state["seen"], dtype=np.bool_)
        scores = state["scores"]
        self._scores = None if scores is None else np.array(scores, dtype=np.float64)


def information_gain(
    belief: FloatArray, predictions: FloatArray, hazard: float, epsilon: float
) -> FloatArray:
    """Per action: the entropy of the belief before the reading less its expected entropy
    after it (bits, >= 0)."""
    before = float(_entropy(swap_prior(np.asarray(belief, dtype=np.float64), hazard)))
    return before - expected_entropy(belief, predictions, hazard, epsilon)[0]


STRATEGIES[ActivePerception.kind] = ActivePerception
