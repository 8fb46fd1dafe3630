"""The belief and the number of distinct SMCs after every step of a batch fold, equal to what
the step-by-step fold gives after each step (``SMCModel.fold_traced``).

A window belief (:mod:`sct_model.belief`) after a step is, per history length h and object o,
``softmax_o`` of the sum of the last ``window`` log-evidences ``log(epsilon + p_o^h)`` of the
episode's steps at which h has a context and some object is known, an object not yet met
counting the floor ``log(epsilon)`` (its p is 0).  The step-by-step fold sums a window with
``math.fsum`` (correctly rounded); here each log-evidence x is split exactly into two integers
``hi = x * 2**40`` rounded and ``lo = (x - hi / 2**40) * 2**90``, whose window sums numpy adds
exactly (integer cumulative sums, modulo 2**64), and ``hi_sum / 2**40 + lo_sum / 2**90`` is the
correctly rounded sum: the same float.  A window whose evidence does not split so (a value
very near 0, a window of more than 16 steps) is summed by ``math.fsum``.  Logarithms and
exponentials are ``math``'s, as the step-by-step fold's, never numpy's.

The number of distinct SMCs of h after a step is the count before the batch plus the keys
met for the first time up to that step that the counts did not hold before the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sct_model.counts import distinct

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

_HI = float(2**40)
_LO = float(2**90)
_TINY = 2.0**-38
"""Below this (and above 0) a log-evidence does not split into the two integers exactly."""
_MOST_SPLIT = 16
"""The longest window whose integer sums stay exact as floats (|x| < 2**13 here)."""


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Per point of a batch (each episode's opening observation, then each step), the
    belief per history length and object and the distinct SMCs per history length."""

    objects: tuple[str, ...]
    """The model's objects after the batch, in the order of :attr:`SMCModel.object_labels`."""
    known: IntArray
    """Per point, how many of :attr:`objects` (the first ones) the model knows there."""
    belief: tuple[FloatArray, ...]
    """Per history length (in the model's order), shape (points, len(objects)): the belief
    in each known object, as ``SMCModel.belief_values`` gives it (0 for one not known)."""
    smcs: IntArray
    """Shape (points, history lengths): ``SMCModel.n_smcs(h)`` after each point."""


@dataclass(frozen=True, slots=True)
class RowEvidence:
    """The log-evidence of one history length over a batch, for :func:`window_belief`."""

    values: FloatArray
    """Shape (n, objects): the prefix (the window's evidence before the batch, where the
    first segment continues an episode) and then every step at which the belief integrates,
    in order."""
    episode_start: IntArray
    """Per entry of ``values``, the index of the first entry of its episode."""
    integrated: IntArray
    """Per point, how many entries of ``values`` exist after it (0 before any)."""
    steps: IntArray
    """Per point, the steps the belief has integrated in the point's episode so far."""


def window_sums(values: FloatArray, episode_start: IntArray, window: int) -> FloatArray:
    """Per entry j and column, the correctly rounded sum of entries max(j - window + 1,
    episode_start[j]) .. j of the column (``math.fsum`` of the window)."""
    n = len(values)
    out = np.empty_like(values)
    if n == 0:
        return out
    ends = np.arange(n)
    begins = np.maximum(ends - window + 1, episode_start)
    for col in range(values.shape[1]):
        x = values[:, col]
        tiny = (x != 0) & (np.abs(x) < _TINY)
        if window > _MOST_SPLIT or tiny.any() or not np.isfinite(x).all():
            column = x.tolist()
            sums = [
                math.fsum(column[b : e + 1])
                for b, e in zip(begins.tolist(), ends.tolist(), strict=True)
            ]
            out[:, col] = sums
            continue
        hi_f = np.rint(x * _HI)
        hi = hi_f.astype(np.int64)
        lo = ((x - hi_f / _HI) * _LO).astype(np.int64)
        with np.errstate(over="ignore"):
            hi_sum = _ranged(hi, begins, ends)
            lo_sum = _ranged(lo, begins, ends)
        out[:, col] = hi_sum.astype(np.float64) / _HI + lo_sum.astype(np.float64) / _LO
    return out


def _ranged(x: IntArray, begins: IntArray, ends: IntArray) -> IntArray:
    """Sums of x[b..e] (int64, exact where the sum fits, whatever the running sum does)."""
    total = np.concatenate(([0], np.cumsum(x)))
    out: IntArray = total[ends + 1] - total[begins]
    return out


def window_belief(evidence: RowEvidence, known: IntArray, window: int) -> FloatArray:
    """Per point, the normalised window belief in each known object (``Belief.values``): uniform
    where the episode has integrated no step, else the softmax of the window sums."""
    points, k_all = len(known), evidence.values.shape[1]
    out = np.zeros((points, k_all), dtype=np.float64)
    if points == 0 or k_all == 0:
        return out
    sums = window_sums(evidence.values, evidence.episode_start, window)
    for k in distinct(np.sort(known)).tolist():
        if k == 0:
            continue
        at = known == k
        fresh = at & (evidence.steps == 0)
        out[fresh, :k] = 1.0 / k
        scored = np.flatnonzero(at & (evidence.steps > 0))
        if not len(scored):
            continue
        scores = sums[evidence.integrated[scored] - 1, :k]
        shifted = scores - scores.max(axis=1, keepdims=True)
        w = np.array(list(map(math.exp, shifted.ravel().tolist())), dtype=np.float64)
        w = w.reshape(len(scored), k)
        if k <= 2:  # the builtin sum of one or two floats is their one rounded sum
            total = w[:, 0] if k == 1 else w[:, 0] + w[:, 1]
        else:
            total = np.array([sum(row) for row in w.tolist()], dtype=np.float64)
        out[scored, :k] = w / total[:, None]
    return out


def log_evidence(likelihoods: FloatArray, epsilon: float) -> FloatArray:
    """``math.log(epsilon + p)`` of every likelihood (``math``'s logarithm, as the fold's)."""
    flat = (likelihoods + epsilon).ravel().tolist()
    return np.array(list(map(math.log, flat)), dtype=np.float64).reshape(likelihoods.shape)


def new_keys(keys: IntArray, before: IntArray) -> IntArray:
    """Per position of ``keys``, 1 where a key occurs for the first time in ``keys`` and
    had no count before (``before``: its count before the batch), else 0."""
    out = np.zeros(len(keys), dtype=np.int64)
    if not len(keys):
        return out
    _, first = np.unique(keys, return_index=True)
    out[first[before[first] == 0]] = 1
    return out


def point_values(per_step: IntArray, at_points: IntArray, start: int) -> IntArray:
    """``start`` plus the running sum of ``per_step`` through the step before each point's
    index in ``at_points`` (a point after step k has index k + 1)."""
    running = np.concatenate(([0], np.cumsum(per_step)))
    out: IntArray = running[at_points] + start
    return out
