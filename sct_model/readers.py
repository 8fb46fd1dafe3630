"""Reading-only readers: models of one object's reading sequence that ignore the actions.

The baselines a recognition study sets beside the SMC belief (issue 25): if a model of the
readings s(0), s(1), ... alone, without the actions that caused them, names the object as well,
the contingencies are not what recognises it.

* :class:`NGramReader`: p(s(t) | s(t-k), ..., s(t-1)), a k-th order chain over the readings,
  smoothed by shrinkage towards shorter contexts, from the uniform 1/S up:
  ``q^0 = (N(s) + m/S) / (N + m)``, ``q^j = (N(c^j, s) + m q^(j-1)) / (N(c^j) + m)`` with c^j the
  last j readings and m the ``prior`` (the shrinkage :meth:`SMCModel.p_mixture` applies over h).
* :class:`HMMReader`: a hidden Markov model with a few hidden states, fitted by Baum-Welch
  (expectation-maximisation, scaled forward-backward) to the object's reading sequences; at test
  its forward filter gives p(s(t) | s(0..t-1)).
* :class:`ObjectReaders`: both kinds per object, counted from labelled readings and asked,
  step by step, for every object's probability of the next reading.

Pure numpy; every draw from the generator it is given.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["HMMReader", "NGramReader", "ObjectReaders"]


def _tail(history: Sequence[int], k: int) -> tuple[int, ...]:
    """The last ``k`` readings of ``history`` (fewer if it is shorter), oldest first."""
    items = tuple(int(c) for c in history)
    return items[max(0, len(items) - k) :]


class NGramReader:
    """A smoothed chain of order ``order`` over the readings 0..n_sensors-1 (module docstring)."""

    def __init__(self, n_sensors: int, order: int, prior: float = 2.0) -> None:
        if n_sensors < 1 or order < 0 or prior <= 0:
            raise ValueError(
                f"n_sensors {n_sensors}, order {order}, prior {prior}; "
                "allowed: n_sensors >= 1, order >= 0, prior > 0"
            )
        self.n_sensors, self.order, self.prior = n_sensors, order, float(prior)
        # counts[j][c_1, ..., c_j, s]: readings s after the context c (oldest first)
        self.counts = [np.zeros((n_sensors,) * (j + 1)) for j in range(order + 1)]

    def count(self, history: Sequence[int], s: int) -> None:
        """Count reading ``s`` after ``history`` (the readings before it, oldest first; only
        its last ``order`` matter, a shorter one counts the shorter contexts only)."""
        last = _tail(history, self.order)
        for j in range(len(last) + 1):
            self.counts[j][(*last[len(last) - j :], int(s))] += 1

    def predict(self, history: Sequence[int]) -> np.ndarray:
        """p(s | history) for every s: the shrinkage of the module docstring."""
        m = self.prior
        q = (self.counts[0] + m / self.n_sensors) / (float(np.sum(self.counts[0])) + m)
        last = _tail(history, self.order)
        for j in range(1, len(last) + 1):
            row = self.counts[j][last[len(last) - j :]]
            q = (row + m * q) / (float(np.sum(row)) + m)
        return q


@dataclass(frozen=True)
class HMMReader:
    """A hidden Markov model of readings: ``initial[i]`` = p(z(0) = i), ``transition[i, j]`` =
    p(z(t+1) = j | z(t) = i), ``emission[i, s]`` = p(s(t) = s | z(t) = i)."""

    initial: np.ndarray
    transition: np.ndarray
    emission: np.ndarray

    def __post_init__(self) -> None:
        k = self.initial.shape[0]
        if (
            self.transition.shape != (k, k)
            or self.emission.ndim != 2
            or (self.emission.shape[0] != k)
        ):
            raise ValueError("initial (K,), transition (K, K) and emission (K, S) must agree")
        for name, m in (("initial", self.initial), ("transition", self.transition),
                        ("emission", self.emission)):  # fmt: skip
            if np.min(m) < 0 or not np.allclose(np.sum(m, axis=-1), 1.0):
                raise ValueError(f"{name}: rows must be probabilities summing to 1")

    @property
    def n_states(self) -> int:
        return int(self.initial.shape[0])

    def start(self) -> np.ndarray:
        """The filter before any reading: p(z(0))."""
        return self.initial.copy()

    def predict(self, prior: np.ndarray) -> np.ndarray:
        """p(s) for every s, given ``prior`` = p(z(t) | s(0..t-1))."""
        return np.asarray(prior @ self.emission)

    def update(self, prior: np.ndarray, s: int) -> np.ndarray:
        """p(z(t+1) | s(0..t)) from ``prior`` = p(z(t) | s(0..t-1)) and the reading s(t) = s."""
        post = prior * self.emission[:, int(s)]
        total = float(np.sum(post))
        post = post / total if total > 0 else np.full(self.n_states, 1.0 / self.n_states)
        return np.asarray(post @ self.transition)

    def log_likelihood(self, readings: Sequence[int]) -> float:
        """log p(s(0..T-1)) by the forward algorithm (scaled)."""
        belief, total = self.start(), 0.0
        for s in readings:
            p = float(self.predict(belief)[int(s)])
            if p <= 0:
                return -np.inf
            total += np.log(p)
            belief = self.update(belief, s)
        return float(total)

    @classmethod
    def fit(
        cls,
        sequences: Sequence[Sequence[int]],
        n_states: int,
        n_sensors: int,
        rng: np.random.Generator,
        *,
        iterations: int = 30,
        tol: float = 1e-4,
        pseudo: float = 0.01,
    ) -> tuple[HMMReader, list[float]]:
        """Baum-Welch from a random start drawn from ``rng``: the model and the log-likelihood
        of ``sequences`` before each re-estimation (it rises; it stops when a step gains less
        than ``tol`` per reading). ``pseudo`` counts are added to every expected count, so no
        probability is 0."""
        seqs = [np.asarray(q, dtype=np.int64) for q in sequences if len(q)]
        if not seqs or n_states < 1:
            raise ValueError("Baum-Welch needs a non-empty sequence and n_states >= 1")
        if any(np.min(q) < 0 or np.max(q) >= n_sensors for q in seqs):
            raise ValueError(f"readings must lie in 0..{n_sensors - 1}")
        longest = max(len(q) for q in seqs)  # one batch, shorter sequences padded at the end
        obs = np.zeros((len(seqs), longest), dtype=np.int64)
        mask = np.zeros((len(seqs), longest), dtype=bool)
        for i, q in enumerate(seqs):
            obs[i, : len(q)], mask[i, : len(q)] = q, True
        n_readings = sum(len(q) for q in seqs)
        model = cls(
            rng.dirichlet(np.ones(n_states)),
            rng.dirichlet(np.ones(n_states), size=n_states),
            rng.dirichlet(np.ones(n_sensors), size=n_states),
        )
        history: list[float] = []
        for _ in range(iterations):
            init = np.full(n_states, pseudo)
            trans = np.full((n_states, n_states), pseudo)
            emit = np.full((n_states, n_sensors), pseudo)
            history.append(model._expect(obs, mask, init, trans, emit))
            model = cls(
                init / np.sum(init),
                trans / np.sum(trans, axis=1, keepdims=True),
                emit / np.sum(emit, axis=1, keepdims=True),
            )
            if len(history) > 1 and history[-1] - history[-2] < tol * n_readings:
                break
        return model, history

    def _expect(
        self,
        obs: np.ndarray,
        mask: np.ndarray,
        init: np.ndarray,
        trans: np.ndarray,
        emit: np.ndarray,
    ) -> float:
        """Add the expected counts of the sequences ``obs`` (N, T; readings where ``mask``, the
        padding after them tells nothing) to ``init``, ``trans`` and ``emit``; their
        log-likelihood (scaled forward-backward)."""
        n, t_len = obs.shape
        a = self.transition
        e = np.where(mask[:, :, None], self.emission.T[obs], 1.0)  # (N, T, K): p(s(t) | z)
        alpha = np.empty((t_len, n, self.n_states))
        scale = np.empty((t_len, n))
        f = self.initial[None, :] * e[:, 0]
        for t in range(t_len):
            if t:
                f = (alpha[t - 1] @ a) * e[:, t]
            scale[t] = np.sum(f, axis=1)
            alpha[t] = f / scale[t][:, None]
        beta = np.ones((n, self.n_states))
        for t in range(t_len - 1, -1, -1):
            real = mask[:, t]
            gamma = alpha[t] * beta
            gamma /= np.sum(gamma, axis=1, keepdims=True)
            np.add.at(emit.T, obs[real, t], gamma[real])
            if t == 0:
                init += np.sum(gamma, axis=0)
                break
            nxt = e[:, t] * beta / scale[t][:, None]  # (N, K): e_j beta_j / c_t
            trans += a * np.einsum("ni,nj->ij", alpha[t - 1][real], nxt[real])
            beta = nxt @ a.T
        return float(np.sum(np.log(scale)))


class ObjectReaders:
    """Per object, the n-gram readers of ``orders`` and an HMM of ``hmm_states`` states (at most
    ``iterations`` Baum-Welch steps, the best of ``restarts`` starts), learnt from labelled
    readings (:meth:`learn`, then :meth:`fit`) and asked at test, step by step, for every
    object's p of the next reading (:meth:`start`, :meth:`evidence`).

    The history the n-grams condition on runs across swaps, as the SMC belief's context does; so
    does each object's HMM filter. A learning sequence for the HMM is a run of readings with one
    object in front."""

    def __init__(
        self,
        n_sensors: int,
        *,
        orders: Sequence[int] = (1, 2, 3),
        hmm_states: int = 6,
        prior: float = 2.0,
        iterations: int = 100,
        restarts: int = 3,
        piece: int = 100,
    ) -> None:
        if hmm_states < 1 or not orders or min(orders) < 1 or restarts < 1 or piece < 2:
            raise ValueError("hmm_states, restarts >= 1, piece >= 2 and every order >= 1")
        self.n_sensors, self.orders, self.prior = n_sensors, tuple(orders), prior
        self.hmm_states, self.iterations = hmm_states, iterations
        self.restarts, self.piece = restarts, piece
        self.ngrams: dict[str, dict[int, NGramReader]] = {}
        self.sequences: dict[str, list[list[int]]] = {}
        self.hmms: dict[str, HMMReader] = {}
        self.fit_history: dict[str, list[float]] = {}
        self.history: deque[int] = deque(maxlen=max(self.orders))
        self._last: str | None = None
        self.filters: dict[str, np.ndarray] = {}

    @property
    def names(self) -> tuple[str, ...]:
        """The readers, as the studies name them: ``ngram1``.., ``hmm``."""
        return (*(f"ngram{k}" for k in self.orders), "hmm")

    def learn(self, label: str | None, s: int) -> None:
        """Reading ``s`` came with ``label`` in front (None: no object, only a context)."""
        if label is not None:
            grams = self.ngrams.setdefault(
                label, {k: NGramReader(self.n_sensors, k, self.prior) for k in self.orders}
            )
            for reader in grams.values():
                reader.count(self.history, s)
            runs = self.sequences.setdefault(label, [])
            if self._last != label:
                runs.append([])
            runs[-1].append(int(s))
        self._last = label
        self.history.append(int(s))

    def fit(self, rng: np.random.Generator) -> None:
        """Fit every object's HMM to its sequences (Baum-Welch, in sorted order of objects;
        ``restarts`` starts each, the one of the highest likelihood kept). A sequence longer
        than ``piece`` readings is cut into pieces of that length, fitted as sequences of their
        own (they run in lockstep, so a step costs ``piece`` steps of numpy)."""
        for label in sorted(self.sequences):
            pieces = [
                run[i : i + self.piece]
                for run in self.sequences[label]
                for i in range(0, len(run), self.piece)
            ]
            fits = [
                HMMReader.fit(
                    pieces, self.hmm_states, self.n_sensors, rng, iterations=self.iterations
                )
                for _ in range(self.restarts)
            ]
            self.hmms[label], self.fit_history[label] = max(fits, key=lambda f: f[1][-1])

    def start(self, s: int) -> None:
        """The test begins with reading ``s`` (no evidence: nothing predicted it)."""
        self.history.clear()
        self.filters = {o: hmm.update(hmm.start(), s) for o, hmm in self.hmms.items()}
        self.history.append(int(s))

    def evidence(self, s: int, objects: Sequence[str]) -> dict[str, dict[str, float]]:
        """Per reader, per object: p_o(s | the readings so far); then ``s`` joins them. An
        object never learnt gets 0."""
        out: dict[str, dict[str, float]] = {n: {} for n in self.names}
        for o in objects:
            grams = self.ngrams.get(o)
            for k in self.orders:
                out[f"ngram{k}"][o] = (
                    0.0 if grams is None else float(grams[k].predict(self.history)[s])
                )
            hmm = self.hmms.get(o)
            if hmm is None:
                out["hmm"][o] = 0.0
            else:
                out["hmm"][o] = float(hmm.predict(self.filters[o])[s])
                self.filters[o] = hmm.update(self.filters[o], s)
        self.history.append(int(s))
        return out
