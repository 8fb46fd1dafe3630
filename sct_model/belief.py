"""Belief about the object in front of the agent (III-B-2, Fig. 5).

For each object o and history length h the model keeps its own SMC set p_o^h.  At every step
(c^h(t), a(t), s(t+1)) the belief integrates the conditional probability of that step under
each object's SMCs, ``p_o^h(s(t+1) | a(t), c^h(t))``, computed *before* the step is counted
(a prediction, so a step never votes for the object it is being counted for).  Two documented
integrations, normalised across objects for every h:

``window`` (default)
    The log-likelihood of the last ``window`` steps,
    ``L_o^h(t) = sum_{k > t - window} log(epsilon + p_o^h(k))``, and
    ``belief_o^h = softmax_o(L_o^h)``.  Old evidence leaves the window entirely, so after an
    object swap the belief follows the new object within about ``window`` steps.
``leaky``
    A leaky integrator of the probabilities,
    ``b_o^h(t) = decay * b_o^h(t-1) + (1 - decay) * p_o^h(t)``, and
    ``belief_o^h = b_o^h / sum_o b_o^h`` (uniform while every b is 0).
``bayes``
    A Bayes filter over the object in front, which the experimenter may swap for another at
    any step with probability ``hazard`` (issue 25):
    ``b_t(o) ∝ (epsilon + p_o^h(t)) * [(1 - H) b_{t-1}(o) + H / (K - 1) sum_{o' != o} b_{t-1}(o')]``
    over the K objects (:func:`bayes_step`; with one object its belief is 1).  It starts
    uniform with each episode.  With ``hazard`` 0 it is the plain product of the
    likelihoods since the episode began, normalised (to within rounding: a belief that
    underflows to 0 stays 0); with a hazard no object's belief falls below about
    ``H / (K - 1)`` times the others' before a step, so the filter turns to a new object
    within a few informative steps, however long the old one was in front.  An object met
    in the middle of an episode joins each history length's filter at that filter's next
    step with belief 0 before the step's swap: a swap to it is its only way in, as the
    hazard model has it (with hazard 0 it never gains belief in that episode).

A history length whose context does not exist yet at a step adds no evidence for that step.

``mixture`` (off by default) adds one more belief, over the history lengths mixed: the
evidence of a step for object o is the shrinkage mixture of its SMC sets,
``q_o^0 = 1 / S``, ``q_o^h = (N_o(s', a, c^h) + prior * q_o^{h'}) / (N_o(a, c^h) + prior)``
through the history lengths whose context exists, shortest first (h' the one before; the form
of :meth:`sct_model.model.SMCModel.p_mixture`), read before the step is counted, and
integrated as above.  It adds evidence from the first step at which the shortest history's
context exists.  Its row comes after the history lengths' (the last of :attr:`Belief.rows`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

METHODS = ("window", "leaky", "bayes")


@dataclass(frozen=True, slots=True)
class BeliefConfig:
    """How evidence is integrated over time (see the module docstring)."""

    method: str = "window"
    window: int = 10
    decay: float = 0.8
    epsilon: float = 0.01
    mixture: bool = False
    prior: float = 2.0
    hazard: float = 0.1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"belief method {self.method!r}; allowed: {', '.join(METHODS)}")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ValueError(f"belief window {self.window!r}; allowed: an integer >= 1")
        if not 0.0 <= self.decay < 1.0:
            raise ValueError(f"belief decay {self.decay!r}; allowed: 0 <= decay < 1")
        if not 0.0 < self.epsilon <= 1.0:
            raise ValueError(f"belief epsilon {self.epsilon!r}; allowed: 0 < epsilon <= 1")
        if not isinstance(self.mixture, bool):
            raise ValueError(f"belief mixture {self.mixture!r}; allowed: True or False")
        if not 0.0 < self.prior < math.inf:
            raise ValueError(f"belief prior {self.prior!r}; allowed: a finite number > 0")
        check_hazard(self.hazard)

    def tag(self) -> str:
        mix = f":mix:{self.prior!r}" if self.mixture else ""
        if self.method == "window":
            return f"window:{self.window}:{self.epsilon!r}{mix}"
        if self.method == "bayes":
            return f"bayes:{self.hazard!r}:{self.epsilon!r}{mix}"
        return f"leaky:{self.decay!r}{mix}"


def check_hazard(hazard: object) -> float:
    """A swap hazard rate: a probability per step, 0 <= hazard <= 1; ValueError otherwise."""
    if (
        isinstance(hazard, bool)
        or not isinstance(hazard, int | float)
        or not 0.0 <= float(hazard) <= 1.0
    ):
        raise ValueError(f"belief hazard {hazard!r}; allowed: a probability, 0 <= hazard <= 1")
    return float(hazard)


def bayes_step(belief: list[float], likelihoods: list[float], hazard: float) -> list[float]:
    """One step of the swap filter: the belief over K objects before a step and each
    object's likelihood of the step (> 0 somewhere), the belief after it, normalised.

    ``prior(o) = (1 - H) b(o) + H / (K - 1) (sum b - b(o))`` (the object may have been swapped
    for any other, uniformly), then ``b'(o) ∝ likelihood(o) prior(o)``."""
    k = len(belief)
    if k > 1 and hazard:
        total = math.fsum(belief)
        share = hazard / (k - 1)
        prior = [(1.0 - hazard) * b + share * (total - b) for b in belief]
    else:
        prior = belief
    post = [p * x for p, x in zip(prior, likelihoods, strict=True)]
    z = math.fsum(post)
    if not z > 0:  # every object with belief predicted nothing (the floor keeps z > 0)
        return [1.0 / k] * k
    return [x / z for x in post]


class Belief:
    """Integrated evidence per object and history length (and, with ``mixture``, one row
    more for the mixture over them); objects join as they are met."""

    def __init__(self, config: BeliefConfig, n_histories: int) -> None:
        self.config = config
        self.rows = n_histories + int(config.mixture)
        """Rows of evidence: one per history length, then the mixture's (if any)."""
        self.objects: list[str] = []
        self._score: list[list[float]] = []  # [object][row: history index, then the mixture]
        self._recent: list[list[deque[float]]] = []
        self._joined: list[list[bool]] = []  # bayes: [object][row], in that row's filter
        self.steps = [0] * self.rows
        """Steps integrated since the last reset, per row."""

    def add_object(self, label: str) -> None:
        if label in self.objects:
            return
        self.objects.append(label)
        window = self.config.window
        # an object met late has had no chance to explain the steps already in the window:
        # they count as the floor (epsilon), as they would for an object that predicted nothing
        floor = math.log(self.config.epsilon)
        recent = [
            deque([floor] * min(window, self.steps[i]), maxlen=window) for i in range(self.rows)
        ]
        self._recent.append(recent)
        self._score.append(
            [math.fsum(d) for d in recent] if self.config.method == "window" else [0.0] * self.rows
        )
        self._joined.append([False] * self.rows)  # bayes: joins at each row's next step

    def reset(self) -> None:
        """Forget the evidence (a new episode); the known objects stay."""
        for o in range(len(self.objects)):
            self._score[o] = [0.0] * self.rows
            for d in self._recent[o]:
                d.clear()
            self._joined[o] = [True] * self.rows
        self.steps = [0] * self.rows

    def observe(self, index: int, likelihoods: list[float]) -> None:
        """Integrate one step at row ``index`` (``histories[index]``, or the mixture's):
        p_o^h of the step for each object."""
        cfg = self.config
        if cfg.method == "bayes":
            self._bayes(index, [cfg.epsilon + p for p in likelihoods])
            return
        self.steps[index] += 1
        if cfg.method == "window":
            eps = cfg.epsilon
            for o, p in enumerate(likelihoods):
                recent = self._recent[o][index]
                recent.append(math.log(eps + p))
                self._score[o][index] = math.fsum(recent)
        else:
            d = cfg.decay
            for o, p in enumerate(likelihoods):
                self._score[o][index] = d * self._score[o][index] + (1.0 - d) * p

    def observe_many(self, index: int, steps: int, likelihoods: list[FloatArray]) -> None:
        """Integrate ``steps`` steps at once at ``histories[index]``.

        ``likelihoods[o]`` holds object o's p_o^h for the last ``len(likelihoods[o])`` of those
        steps (an object met for the first time inside the batch has fewer).  The result equals
        ``steps`` calls of :meth:`observe` (leaky: up to floating-point rounding).
        """
        if steps == 0:
            return
        cfg = self.config
        if cfg.method == "bayes":
            # step by step (a recursion); an object with fewer likelihoods joins where its
            # first one is, as it does in a step-by-step fold
            firsts = [steps - len(lik) for lik in likelihoods]
            values = [lik.tolist() for lik in likelihoods]
            eps = cfg.epsilon
            for j in range(steps):
                self._bayes(
                    index,
                    [
                        eps + v[j - f] if f <= j else None
                        for v, f in zip(values, firsts, strict=True)
                    ],
                )
            return
        self.steps[index] += steps
        for o, lik in enumerate(likelihoods):
            if cfg.method == "window":
                recent = self._recent[o][index]
                # steps of the batch before the object was met count as the floor (epsilon),
                # as they do when it is met in a step-by-step fold
                missing = min(steps - len(lik), cfg.window)
                recent.extend([math.log(cfg.epsilon)] * missing)
                recent.extend(math.log(cfg.epsilon + p) for p in lik[-cfg.window :].tolist())
                self._score[o][index] = math.fsum(recent)
            elif len(lik):
                d = cfg.decay
                n = len(lik)
                weights = d ** np.arange(n - 1, -1, -1, dtype=np.float64) * (1.0 - d)
                self._score[o][index] = self._score[o][index] * d**n + float(weights @ lik)

    def _bayes(self, index: int, likelihoods: Sequence[float | None]) -> None:
        """One step of the swap filter at row ``index``: objects with a likelihood that are
        not in the row's filter yet join it (belief 0; uniform at the row's first step),
        then :func:`bayes_step` over the objects in it."""
        members = []
        for o, lik in enumerate(likelihoods):
            if lik is None:
                continue
            if not self._joined[o][index]:
                self._joined[o][index] = True
                self._score[o][index] = 0.0
            members.append(o)
        if self.steps[index] == 0:
            for o in members:
                self._score[o][index] = 1.0 / len(members)
        self.steps[index] += 1
        before = [self._score[o][index] for o in members]
        after = bayes_step(before, [likelihoods[o] or 0.0 for o in members], self.config.hazard)
        for o, b in zip(members, after, strict=True):
            self._score[o][index] = b

    def values(self, index: int) -> dict[str, float]:
        """Normalised belief per object at ``histories[index]`` (uniform without evidence)."""
        k = len(self.objects)
        if k == 0:
            return {}
        scores = [self._score[o][index] for o in range(k)]
        if self.config.method == "window":
            if self.steps[index] == 0:
                return dict.fromkeys(self.objects, 1.0 / k)
            top = max(scores)
            w = [math.exp(s - top) for s in scores]
        elif self.config.method == "bayes":
            if self.steps[index] == 0:
                return dict.fromkeys(self.objects, 1.0 / k)
            w = [s if self._joined[o][index] else 0.0 for o, s in enumerate(scores)]
        else:
            w = scores
        total = sum(w)
        if total <= 0:
            return dict.fromkeys(self.objects, 1.0 / k)
        return {label: x / total for label, x in zip(self.objects, w, strict=True)}

    def state(self) -> dict[str, object]:
        return {
            "objects": list(self.objects),
            "score": [list(row) for row in self._score],
            "recent": [[list(d) for d in row] for row in self._recent],
            "steps": list(self.steps),
            "joined": [list(row) for row in self._joined],
        }

    def load_state(self, state: dict[str, object]) -> None:
        objects = state["objects"]
        assert isinstance(objects, list)
        self.objects = []
        self._score = []
        self._recent = []
        for label in objects:
            self.add_object(str(label))
        score = state["score"]
        recent = state["recent"]
        steps = state["steps"]
        assert isinstance(score, list) and isinstance(recent, list) and isinstance(steps, list)
        self._score = [[float(x) for x in row] for row in score]
        for o, row in enumerate(recent):
            for i, values in enumerate(row):
                self._recent[o][i].extend(float(x) for x in values)
        self.steps = [int(x) for x in steps]
        joined = state.get("joined")
        if isinstance(joined, list):  # (a state saved before the bayes filter: all in)
            self._joined = [[bool(x) for x in row] for row in joined]
        else:
            self._joined = [[True] * self.rows for _ in self.objects]
