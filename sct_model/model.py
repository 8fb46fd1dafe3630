"""The SMC model of section II: h-th order action-conditional Markov models, value system,
action selection and belief, for any set of history lengths at once.

Steps are numbered from the episode's :meth:`SMCModel.reset`: the first ``step(a, s)`` after
``reset(s0)`` is step 0 (a(0), giving s(1)).  Step t counts the SMC (c^h(t), a(t), s(t+1)) for
every h whose context exists, i.e. once the episode has h actions before a(t) (t >= h).
Counts persist across ``reset``; the belief starts afresh with each episode.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sct_model.belief import Belief, BeliefConfig
from sct_model.context import KeySpace
from sct_model.counts import SMCCounts
from sct_model.hashed import HashedContexts
from sct_model.rows import LOW, SHIFT
from sct_model.selection import ContextStats, Decision, DecisionSchema, Strategy
from sct_model.trajectory import (
    RowEvidence,
    Trajectory,
    log_evidence,
    new_keys,
    point_values,
    window_belief,
)

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

MIX = "mix"
"""The name of the belief over the history lengths mixed (:meth:`SMCModel.belief_values`)."""


@dataclass(frozen=True, slots=True)
class Steps:
    """A stretch of steps for :meth:`SMCModel.fold_episodes`: a(t), s(t+1) per step."""

    s0: int | None
    """The first observation of a new episode, or None to continue the current one."""
    actions: Sequence[int] | IntArray
    observations: Sequence[int] | IntArray
    rewards: Sequence[int] | IntArray | None = None
    penalties: Sequence[int] | IntArray | None = None
    objects: Sequence[str | None] | LabelCodes | None = None


@dataclass(frozen=True, slots=True)
class LabelCodes:
    """Object labels of many steps as codes: ``labels[codes[k]]``, -1 for none."""

    codes: IntArray
    labels: tuple[str, ...]


Objects = list[str | None] | LabelCodes


def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} {value!r} is not an integer; allowed: {lo}..{hi}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} {value!r} out of range; allowed: {lo}..{hi}")
    return int(value)


def _check_label(obj: object) -> str | None:
    if obj is None:
        return None
    if not isinstance(obj, str) or not obj:
        raise ValueError(f"object label {obj!r}; allowed: a non-empty string or None")
    return obj


class SMCModel:
    """Sparse SMC counts for a set of history lengths, with value system and belief."""

    def __init__(
        self,
        n_actions: int,
        n_sensors: int,
        histories: Sequence[int] = (1, 2, 3),
        *,
        strategy: Strategy | None = None,
        belief: BeliefConfig | None = BeliefConfig(),  # noqa: B008 - frozen, immutable
    ) -> None:
        _check_int("n_actions", n_actions, 1, 1 << 20)
        _check_int("n_sensors", n_sensors, 1, 1 << 20)
        hs = tuple(histories)
        if not hs:
            raise ValueError("histories is empty; allowed: one or more history lengths >= 1")
        for h in hs:
            _check_int("history length", h, 1, 64)
        if len(set(hs)) != len(hs):
            raise ValueError(f"histories {hs} repeat a length; allowed: distinct lengths >= 1")
        self.n_actions = int(n_actions)
        self.n_sensors = int(n_sensors)
        self.histories: tuple[int, ...] = tuple(sorted(hs))
        self.keys = KeySpace.create(self.n_actions, self.n_sensors, self.histories)
        self.strategy: Strategy = strategy if strategy is not None else DecisionSchema()
        self.belief_config = belief
        self.counts = SMCCounts(self.n_actions, self.n_sensors)
        self.object_counts: dict[str, SMCCounts] = {}
        self._object_ids: dict[str, int] = {}
        self.belief = Belief(belief, len(self.histories)) if belief is not None else None
        self._pending_belief: (
            tuple[list[tuple[int, IntArray, IntArray, int]], list[str], dict[str, int]] | None
        ) = None
        self.episodes = 0
        self.total_steps = 0
        # the current episode, compactly: s(0..t), a(0..t-1), feedback and object per step
        self._sensors = array("i")
        self._actions = array("i")
        self._rewarded = array("b")
        self._penalized = array("b")
        self._step_object = array("i")  # index into object_labels, -1 for none
        self._ctx: list[int | None] = [None] * len(self.histories)
        # the history lengths whose context exists now, and the base pair key of each
        self._present: tuple[int, ...] = ()
        self._bases: list[int] = []
        # per history length: S**h, A**(h-1), S**(h+1) and its first pair key, for rolling
        # the context codes
        self._radix = [
            (self.n_sensors**h, self.n_actions ** (h - 1), self.n_sensors ** (h + 1), offset)
            for h, offset in zip(self.histories, self.keys.offsets, strict=True)
        ]
        # the ids of contexts of the hashed history lengths (None where keyed by code), and
        # the present ones whose context has no id yet (never counted): its words and start
        self.contexts: list[HashedContexts | None] = [
            HashedContexts(h, self.n_actions, self.n_sensors, slots) if hashed else None
            for h, slots, hashed in zip(
                self.histories, self.keys.slots, self.keys.hashed, strict=True
            )
        ]
        self._any_hashed = any(self.keys.hashed)
        self._unkeyed: dict[int, tuple[tuple[int, ...], int]] = {}
        self._stats: ContextStats | None = None
        self._all_allowed = [True] * self.n_actions

    # -- episode --------------------------------------------------------------------------
    @property
    def t(self) -> int:
        """The current time t: s(t) is the latest observation (-1 before the first reset)."""
        return len(self._sensors) - 1

    @property
    def started(self) -> bool:
        return bool(self._sensors)

    def reset(self, s0: int) -> None:
        """Start an episode with its first observation s(0)."""
        s0 = _check_int("sensor value", s0, 0, self.n_sensors - 1)
        self._sensors = array("i", [s0])
        self._actions = array("i")
        self._rewarded = array("b")
        self._penalized = array("b")
        self._step_object = array("i")
        self._ctx = [None] * len(self.histories)
        self._present = ()
        self._bases = []
        self._unkeyed = {}
        self._stats = None
        self.episodes += 1
        self._pending_belief = None  # the belief starts afresh
        if self.belief is not None:
            self.belief.reset()

    def _require_episode(self) -> None:
        if not self._sensors:
            raise RuntimeError("no episode: call reset(s0) with the first observation first")

    def _object_table(self, label: str) -> SMCCounts:
        table = self.object_counts.get(label)
        if table is None:
            table = self.object_counts[label] = SMCCounts(self.n_actions, self.n_sensors)
            self._object_ids[label] = len(self._object_ids)
            if self.belief is not None:
                self.belief.add_object(label)
        return table

    def _object_index(self, label: str) -> int:
        return self._object_ids[label]

    def _update_contexts(self) -> None:
        t = len(self._actions)
        ks = self.keys
        self._ctx = [
            ks.context(h, self._sensors, self._actions, t) if t >= h else None
            for h in self.histories
        ]
        present = [i for i, c in enumerate(self._ctx) if c is not None]
        self._present = tuple(self.histories[i] for i in present)
        self._unkeyed = {}
        self._bases = [self._current_base(i, self._ctx[i]) for i in present]  # type: ignore[arg-type]
        self._stats = None

    def _current_base(self, i: int, ctx: int) -> int:
        """The base pair key of the current context of ``histories[i]``; where a hashed one
        has no id yet, a negative stand-in (no count has it) until the step counts in it."""
        contexts = self.contexts[i]
        if contexts is None:
            return self.keys.pair_base(i, ctx)
        words = contexts.code_words(ctx)
        start = contexts.start(words)
        found = contexts.find(words, start)
        if found is None:
            self._unkeyed[i] = (words, start)
            return -self.n_actions * (i + 1)
        return self.keys.pair_base(i, found)

    def _key_contexts(self) -> None:
        """Ids for the current hashed contexts that have none, as the step counts in them."""
        for i, (words, start) in self._unkeyed.items():
            contexts = self.contexts[i]
            assert contexts is not None
            self._bases[i] = self.keys.pair_base(i, contexts.assign(words, start))
        self._unkeyed = {}

    def _past_base(self, i: int, ctx: int) -> int:
        """The base pair key of a context of ``histories[i]`` counted before."""
        contexts = self.contexts[i]
        if contexts is None:
            return self.keys.pair_base(i, ctx)
        return self.keys.pair_base(i, contexts.assign(contexts.code_words(ctx)))

    # -- learning -------------------------------------------------------------------------
    def step(self, a: int, s_next: int, reward: int = 0, obj: str | None = None) -> None:
        """Fold step t: action a(t) gave s(t+1); ``reward`` +1, -1 or 0; ``obj`` its object.

        Counts N(s(t+1), a(t), c^h(t)) and N(a(t), c^h(t)), the reward or penalty, and, with
        an object label, the object's own SMC set p_o^h, for every h whose context exists.
        The hot path of the live agent: the usual arguments (ints in range) skip the general
        checks, and each context code rolls on to c^h(t+1) in the same pass.
        """
        if not self._sensors:
            self._require_episode()
        A, S = self.n_actions, self.n_sensors
        if type(a) is not int or not 0 <= a < A:
            a = _check_int("action", a, 0, A - 1)
        if type(s_next) is not int or not 0 <= s_next < S:
            s_next = _check_int("sensor value", s_next, 0, S - 1)
        if type(reward) is int and reward == 0:
            r = p = 0
        elif isinstance(reward, bool) or reward not in (-1, 0, 1):
            raise ValueError(f"reward {reward!r}; allowed: -1 (penalty), 0 (none), +1 (reward)")
        else:
            r = 1 if reward == 1 else 0
            p = 1 if reward == -1 else 0
        table = None
        if obj is not None or self.object_counts or self._pending_belief is not None:
            table = self._before_labelled_step(a, s_next, obj)
        if self._unkeyed:
            self._key_contexts()
        bases = self._bases
        self.counts.observe(bases, a, s_next, r, p)
        if table is not None:
            table.observe(bases, a, s_next, r, p)
        self._sensors.append(s_next)
        self._actions.append(a)
        self._rewarded.append(r)
        self._penalized.append(p)
        self._step_object.append(-1 if obj is None else self._object_index(obj))
        self.total_steps += 1
        self._stats = None
        ctx = self._ctx
        if len(bases) < len(ctx) or self._any_hashed:  # contexts begin to exist, or ids
            self._roll_contexts(a, s_next, len(bases) < len(ctx))
            return
        for i, (s_mod, a_mod, s_high, offset) in enumerate(self._radix):
            c: int = ctx[i]  # type: ignore[assignment]
            # c^h(t+1) from c^h(t): shift s(t+1) into the sensors, a(t) into the actions
            c = s_next + S * (c % s_high % s_mod) + s_high * (a + A * (c // s_high % a_mod))
            ctx[i] = c
            bases[i] = offset + A * c

    def _roll_contexts(self, a: int, s_next: int, early: bool) -> None:
        """:meth:`step`'s roll of the contexts where some are new or hashed."""
        if early:
            self._update_contexts()
            return
        A, S = self.n_actions, self.n_sensors
        ctx, bases = self._ctx, self._bases
        for i, (s_mod, a_mod, s_high, _) in enumerate(self._radix):
            c: int = ctx[i]  # type: ignore[assignment]
            c = s_next + S * (c % s_high % s_mod) + s_high * (a + A * (c // s_high % a_mod))
            ctx[i] = c
            bases[i] = self._current_base(i, c)

    def _before_labelled_step(self, a: int, s_next: int, obj: str | None) -> SMCCounts | None:
        """What a step does first where objects are known: check the label, integrate the
        belief; the object's SMC set, to count the step in."""
        if obj is not None:
            obj = _check_label(obj)
        if self._pending_belief is not None:
            self._settle_belief()
        table = self._object_table(obj) if obj is not None else None
        if self.belief is not None and self.object_counts:
            self._observe_belief(a, s_next)
        return table

    def _observe_belief(self, a: int, s_next: int) -> None:
        """Feed the belief p_o^h(s(t+1) | a(t), c^h(t)) of every object, before counting
        (and, with the mixture, the shrinkage over h of the same counts)."""
        assert self.belief is not None
        tables = list(self.object_counts.values())
        S = self.n_sensors
        cfg = self.belief.config
        if cfg.mixture:
            self._observe_mixture(a, s_next, tables, cfg.prior)
            return
        for i, c in enumerate(self._ctx):
            if c is None:
                continue
            pair = self._bases[i] + a
            lik = []
            for tab in tables:
                n_pair = tab.pair(pair)[0]
                lik.append(tab.smc.get(pair * S + s_next)[0] / n_pair if n_pair else 0.0)
            self.belief.observe(i, lik)

    def _observe_mixture(self, a: int, s_next: int, tables: list[SMCCounts], k: float) -> None:
        """:meth:`_observe_belief` with the mixture row: from 1/S up through the history
        lengths whose context exists, ``q = (N(s', a, c^h) + k q) / (N(a, c^h) + k)``."""
        assert self.belief is not None
        S = self.n_sensors
        q = [1.0 / S] * len(tables)
        for i, c in enumerate(self._ctx):
            if c is None:
                continue
            pair = self._bases[i] + a
            lik = []
            for o, tab in enumerate(tables):
                n_pair = tab.pair(pair)[0]
                n_key = tab.smc.get(pair * S + s_next)[0] if n_pair else 0
                lik.append(n_key / n_pair if n_pair else 0.0)
                q[o] = (n_key + k * q[o]) / (n_pair + k)
            self.belief.observe(i, lik)
        if self._ctx[0] is not None:  # the shortest history's context exists
            self.belief.observe(len(self.histories), q)

    def feedback(self, t: int, value: int) -> None:
        """A reward (+1) or penalty (-1) that arrives late, for step t of this episode.

        Applied to step t's contexts exactly as if it had been passed to that ``step``.  A step
        takes at most one reward and at most one penalty.
        """
        self._require_episode()
        n_steps = len(self._actions)
        if n_steps == 0:
            raise ValueError(f"feedback for step {t!r}, but this episode has no step yet")
        t = _check_int("step", t, 0, n_steps - 1)
        if isinstance(value, bool) or value not in (-1, 1):
            raise ValueError(f"feedback value {value!r}; allowed: +1 (reward) or -1 (penalty)")
        marks = self._rewarded if value == 1 else self._penalized
        if marks[t]:
            what = "reward" if value == 1 else "penalty"
            raise ValueError(f"step {t} already has a {what}; a step takes at most one")
        marks[t] = 1
        r, p = (1, 0) if value == 1 else (0, 1)
        code = self._step_object[t]
        table = self.object_counts[self.object_labels[code]] if code >= 0 else None
        a = self._actions[t]
        s_next = self._sensors[t + 1]
        for i, h in enumerate(self.histories):
            if t < h:
                continue
            ctx = self.keys.context(h, self._sensors, self._actions, t)
            base = self._past_base(i, ctx)
            key = (base + a) * self.n_sensors + s_next
            self.counts.add_feedback(key, base, a, r, p)
            if table is not None:
                table.add_feedback(key, base, a, r, p)
        self._stats = None

    def extend(
        self,
        actions: Sequence[int] | IntArray,
        observations: Sequence[int] | IntArray,
        rewards: Sequence[int] | IntArray | None = None,
        penalties: Sequence[int] | IntArray | None = None,
        objects: Sequence[str | None] | None = None,
    ) -> None:
        """Fold many steps of the current episode at once (vectorized).

        Equivalent to ``step(actions[k], observations[k], ...)`` for every k: the counts are
        identical, the belief equal up to floating-point rounding.  ``rewards`` and
        ``penalties`` are 0/1 per step; ``objects`` a label (or None) per step.
        """
        self._require_episode()
        self.fold_episodes([Steps(None, actions, observations, rewards, penalties, objects)])

    def fold_episodes(self, segments: Sequence[Steps]) -> None:
        """Fold several stretches of steps at once: the first may continue the current
        episode (``s0`` None), every other starts a new one (``reset(s0)`` then its steps).

        Counts of all but the last stretch are merged in one go; the belief, which starts
        afresh with each episode, is integrated over the last one only: the state equals that
        of ``reset``/``step`` calls in order.
        """
        checked = [self._check_steps(k, seg) for k, seg in enumerate(segments)]
        if not checked:
            return
        if checked[0][0] is None:
            self._require_episode()
            self._settle_belief()  # these steps come after the last batch's
        else:
            self._pending_belief = None  # a new episode: that belief is reset anyway
        *bulk, last = checked
        merged: list[tuple[IntArray, IntArray, IntArray, IntArray]] = []
        for s0, a_arr, s_arr, r_arr, p_arr, labels in bulk:
            codes = self._intern_objects(labels)
            if s0 is None:
                sens, acts, t0 = self._episode_tail(), self._action_tail(), len(self._actions)
            else:
                self.episodes += 1
                sens, acts, t0 = np.array([s0], dtype=np.int64), np.empty(0, np.int64), 0
            for _i, keys, first in self._stretch_keys(sens, acts, t0, s_arr, a_arr):
                merged.append((keys, r_arr[first:], p_arr[first:], codes[first:]))
            self.total_steps += len(a_arr)
        self._merge(merged)
        s0, a_arr, s_arr, r_arr, p_arr, labels = last
        if s0 is not None:
            self.reset(s0)
        self._extend_checked(a_arr, s_arr, r_arr, p_arr, labels)

    @property
    def traceable(self) -> bool:
        """Whether :meth:`fold_traced` can give this model's trajectory: a window belief
        without the mixture, no hashed history length."""
        cfg = self.belief_config
        return (
            self.belief is not None
            and cfg is not None
            and cfg.method == "window"
            and not cfg.mixture
            and not self._any_hashed
        )

    def fold_traced(
        self, segments: Sequence[Steps], smcs: Sequence[int] | None = None
    ) -> Trajectory:
        """:meth:`fold_episodes` of ``segments``, and the belief and distinct SMCs after each
        point (each segment's s0, then each step), equal to what ``belief_values(h)`` and
        ``n_smcs(h)`` give after the same ``reset``/``step`` calls (:mod:`sct_model.trajectory`).
        ``smcs``: ``n_smcs(h)`` of every h now, where the caller keeps them.  Needs
        :attr:`traceable`."""
        if not self.traceable:
            raise ValueError("a trajectory needs a window belief, no mixture, no hashed lengths")
        assert self.belief is not None and self.belief_config is not None
        checked = [self._check_steps(k, seg) for k, seg in enumerate(segments)]
        belief, histories = self.belief, self.histories
        before = [self.n_smcs(h) for h in histories] if smcs is None else list(smcs)
        continues = bool(checked) and checked[0][0] is None
        prefix: list[list[list[float]]] = []  # [row][object] the window's evidence now
        steps_now = [0] * len(histories)
        tail = (np.empty(0, np.int64), np.empty(0, np.int64), 0)
        if continues:
            self._require_episode()
            self._settle_belief()
            prefix = [[list(recent[i]) for recent in belief._recent] for i in range(len(histories))]
            steps_now = list(belief.steps[: len(histories)])
            tail = (self._episode_tail(), self._action_tail(), len(self._actions))
        known_before = len(self.object_counts)
        self.fold_episodes(segments)
        objects = self.object_labels
        ids = self._object_ids
        # the points, the steps and their object codes, over all segments in order
        codes_parts: list[IntArray] = []
        point_at: list[int] = []  # per point, the number of steps before it
        point_segment: list[int] = []
        first_steps: list[int] = []  # per segment, its first step
        g = 0
        for e, (s0, a_arr, _s, _r, _p, labels) in enumerate(checked):
            if isinstance(labels, LabelCodes):
                mapping = np.array([*(ids.get(x, -1) for x in labels.labels), -1], dtype=np.int64)
                codes_parts.append(mapping[np.asarray(labels.codes, dtype=np.int64)])
            else:
                codes_parts.append(
                    np.array([-1 if x is None else ids[x] for x in labels], dtype=np.int64)
                )
            first_steps.append(g)
            n = len(a_arr)
            point_at.extend(range(g if s0 is not None else g + 1, g + n + 1))
            point_segment.extend([e] * (n + (s0 is not None)))
            g += n
        codes = np.concatenate(codes_parts) if codes_parts else np.empty(0, np.int64)
        at = np.asarray(point_at, dtype=np.int64)
        points = (at, np.asarray(point_segment, dtype=np.int64))
        starts = np.asarray(first_steps, dtype=np.int64)
        # objects known after k steps: those before, and each met in order of its first step
        known_after = np.maximum(
            np.concatenate(([0], np.maximum.accumulate(codes + 1))), known_before
        )
        known = known_after[at]
        cfg = self.belief_config
        rows: list[FloatArray] = []
        counts: list[IntArray] = []
        for i in range(len(histories)):
            keys, steps = self._trace_keys(i, checked, starts, tail)
            fresh = new_keys(keys, self.counts.smc.get_many(keys)[:, 0] - _occurrences(keys))
            per_step = np.zeros(g, dtype=np.int64)
            per_step[steps] = fresh
            counts.append(point_values(per_step, at, before[i]))
            on = known_after[steps + 1] > 0  # the belief integrates where an object is known
            keys, steps = keys[on], steps[on]
            lik = self._trace_likelihoods(keys, codes[steps], len(objects))
            evidence = self._trace_evidence(
                log_evidence(lik, cfg.epsilon),
                steps,
                points,
                starts,
                prefix[i] if continues else [],
                steps_now[i],
                math.log(cfg.epsilon),
            )
            rows.append(window_belief(evidence, known, cfg.window))
        smcs_out = np.stack(counts, axis=1) if counts else np.zeros((len(at), 0), np.int64)
        return Trajectory(objects, known, tuple(rows), smcs_out)

    def _trace_keys(
        self,
        i: int,
        checked: Sequence[tuple[int | None, IntArray, IntArray, IntArray, IntArray, Objects]],
        starts: IntArray,
        tail: tuple[IntArray, IntArray, int],
    ) -> tuple[IntArray, IntArray]:
        """The SMC keys of ``histories[i]`` of the steps of all segments that have its
        context, and the index of each step (counted over all segments)."""
        keys_parts: list[IntArray] = []
        step_parts: list[IntArray] = []
        h = self.histories[i]
        for k, (s0, a_arr, s_arr, _r, _p, _labels) in enumerate(checked):
            if s0 is None:
                sens, acts, t0 = tail
            else:
                sens, acts, t0 = np.array([s0], dtype=np.int64), np.empty(0, np.int64), 0
            start = max(0, len(acts) - h)
            keys = self.keys.smc_keys(
                i,
                np.concatenate((sens, s_arr))[start:],
                np.concatenate((acts, a_arr))[start:],
            )
            first = max(t0, h) - t0
            keys_parts.append(keys)
            step_parts.append(int(starts[k]) + first + np.arange(len(keys), dtype=np.int64))
        if not keys_parts:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        return np.concatenate(keys_parts), np.concatenate(step_parts)

    def _trace_likelihoods(self, keys: IntArray, codes: IntArray, n_objects: int) -> FloatArray:
        """p_o^h of each step (shape (steps, objects)), from the counts before it: the counts
        now less those of the step and the later ones of the batch."""
        S = self.n_sensors
        pairs = keys // S
        order_k = np.argsort(keys, kind="stable")
        order_p = np.argsort(pairs, kind="stable")
        lik = np.zeros((len(keys), n_objects), dtype=np.float64)
        if not len(keys):
            return lik
        for o, tab in enumerate(self.object_counts.values()):
            is_o = (codes == o).astype(np.int64)
            n_key = tab.smc.get_many(keys)[:, 0] - _from_here(keys, is_o, order_k)
            n_pair = tab.pair_n_many(pairs) - _from_here(pairs, is_o, order_p)
            np.divide(n_key, n_pair, out=lik[:, o], where=n_pair > 0)
        return lik

    def _trace_evidence(
        self,
        values: FloatArray,
        steps: IntArray,
        points: tuple[IntArray, IntArray],
        starts: IntArray,
        prefix: list[list[float]],
        steps_now: int,
        floor: float,
    ) -> RowEvidence:
        """:class:`RowEvidence` of one row: the window now (an object met since counts the
        floor), then the evidence of the integrated ``steps`` (indices over the batch);
        ``points``: per point, the steps before it and its segment."""
        at, point_segment = points
        d = len(prefix[0]) if prefix else 0
        head = np.full((d, values.shape[1]), floor, dtype=np.float64)
        for o, recent in enumerate(prefix):
            head[:, o] = recent
        segment = np.searchsorted(starts, steps, side="right") - 1
        n = len(steps)
        if n:
            first = np.concatenate(([True], segment[1:] != segment[:-1]))
            begin = np.maximum.accumulate(np.where(first, np.arange(n), 0)) + d
            if d:
                begin[segment == 0] = 0  # the first segment continues the prefix's episode
        else:
            begin = np.empty(0, np.int64)
        done = np.searchsorted(steps, at, side="left")  # integrated steps before each point
        in_segment = done - np.searchsorted(steps, starts[point_segment], side="left")
        episode = in_segment + np.where(point_segment == 0, steps_now, 0)
        return RowEvidence(
            values=np.concatenate((head, values)),
            episode_start=np.concatenate((np.zeros(d, np.int64), begin)),
            integrated=done + d,
            steps=episode,
        )

    def _check_steps(
        self, k: int, seg: Steps
    ) -> tuple[int | None, IntArray, IntArray, IntArray, IntArray, Objects]:
        if seg.s0 is not None:
            _check_int("sensor value", seg.s0, 0, self.n_sensors - 1)
        elif k > 0:
            raise ValueError("only the first stretch may continue the current episode")
        a_arr = np.asarray(seg.actions, dtype=np.int64).reshape(-1)
        s_arr = np.asarray(seg.observations, dtype=np.int64).reshape(-1)
        T = len(a_arr)
        if len(s_arr) != T:
            raise ValueError(f"{T} actions but {len(s_arr)} observations; they pair up per step")
        self._check_range("action", a_arr, self.n_actions)
        self._check_range("sensor value", s_arr, self.n_sensors)
        r_arr = self._flags("rewards", seg.rewards, T)
        p_arr = self._flags("penalties", seg.penalties, T)
        labels: Objects
        if isinstance(seg.objects, LabelCodes):
            labels = seg.objects
            n_labels = len(labels.codes)
            for name in labels.labels:
                _check_label(name)
            if n_labels and (
                np.max(labels.codes) >= len(labels.labels) or np.min(labels.codes) < -1
            ):
                raise ValueError("object label codes out of range of their labels")
        else:
            labels = [None] * T if seg.objects is None else list(seg.objects)
            n_labels = len(labels)
            for each in labels:
                if each is not None and each not in self._object_ids:
                    _check_label(each)
        if n_labels != T:
            raise ValueError(f"{T} steps but {n_labels} object labels")
        return (None if seg.s0 is None else int(seg.s0)), a_arr, s_arr, r_arr, p_arr, labels

    def _episode_tail(self) -> IntArray:
        tail = min(len(self._actions), self.histories[-1])
        return np.asarray(self._sensors[len(self._sensors) - tail - 1 :], dtype=np.int64)

    def _action_tail(self) -> IntArray:
        t0 = len(self._actions)
        tail = min(t0, self.histories[-1])
        return np.asarray(self._actions[t0 - tail :], dtype=np.int64)

    def _stretch_keys(
        self, sens: IntArray, acts: IntArray, t0: int, s_arr: IntArray, a_arr: IntArray
    ) -> list[tuple[int, IntArray, int]]:
        """(history index, SMC keys, index of the first step keyed) of a stretch of steps.

        ``sens``/``acts`` are the episode's last observations/actions before the stretch
        (``len(acts)`` of them, at most the longest history), ``t0`` its first step.
        """
        tail = len(acts)
        sens = np.concatenate((sens, s_arr))
        acts = np.concatenate((acts, a_arr))
        out = []
        for i, h in enumerate(self.histories):
            start = max(0, tail - h)
            keys = self.keys.smc_keys(i, sens[start:], acts[start:], self.contexts[i])
            if len(keys):  # keys cover absolute steps max(t0, h) .. t0 + T - 1
                out.append((i, keys, max(t0, h) - t0))
        return out

    def _intern_objects(self, labels: Objects) -> IntArray:
        """Model object codes of the steps' labels; objects met for the first time join (in
        the order of their first step, as the incremental step has them)."""
        if isinstance(labels, LabelCodes):
            codes = np.asarray(labels.codes, dtype=np.int64)
            present, first = np.unique(codes[codes >= 0], return_index=True)
            mapping = np.full(len(labels.labels) + 1, -1, dtype=np.int64)
            for local in present[np.argsort(first)].tolist():
                label = labels.labels[local]
                self._object_table(label)
                mapping[local] = self._object_ids[label]
            return mapping[codes]  # -1 stays -1 (the last entry)
        codes, new_labels = self._object_codes(labels)
        for label in new_labels:
            self._object_table(label)
        return codes

    def _merge(self, parts: list[tuple[IntArray, IntArray, IntArray, IntArray]]) -> None:
        """Count (keys, rewards, penalties, object codes) stretches, all in one merge."""
        if not parts:
            return
        keys = np.concatenate([p[0] for p in parts])
        rewards = np.concatenate([p[1] for p in parts])
        penalties = np.concatenate([p[2] for p in parts])
        codes = np.concatenate([p[3] for p in parts])
        folded = self.counts.merge_sequence(keys, rewards, penalties)
        for o, label in enumerate(self.object_counts):
            mask = codes == o
            if mask.all():  # every step in front of this object: the same histogram
                self.object_counts[label].merge_histogram(*folded)
            elif mask.any():
                self.object_counts[label].merge_sequence(keys[mask], rewards[mask], penalties[mask])

    def _extend_checked(
        self,
        a_arr: IntArray,
        s_arr: IntArray,
        r_arr: IntArray,
        p_arr: IntArray,
        labels: Objects,
    ) -> None:
        T = len(a_arr)
        if T == 0:
            return
        known = set(self.object_counts)
        codes = self._intern_objects(labels)
        object_list = list(self.object_counts)
        first_seen = {
            label: int(np.argmax(codes == o))
            for o, label in enumerate(object_list)
            if label not in known
        }
        t0 = len(self._actions)
        parts = []
        lazy: list[tuple[int, IntArray, IntArray, int]] = []
        for i, keys, first in self._stretch_keys(
            self._episode_tail(), self._action_tail(), t0, s_arr, a_arr
        ):
            ck = codes[first:]
            lazy.append((i, keys, ck, first))
            parts.append((keys, r_arr[first:], p_arr[first:], ck))
        self._merge(parts)
        if self.belief is not None and object_list and lazy:
            # integrated when next needed: a replay that starts another episode right after
            # never pays for it (the belief starts afresh with each episode)
            self._pending_belief = (lazy, object_list, first_seen)
        self._sensors.frombytes(s_arr.astype(np.int32).tobytes())
        self._actions.frombytes(a_arr.astype(np.int32).tobytes())
        self._rewarded.frombytes(r_arr.astype(np.int8).tobytes())
        self._penalized.frombytes(p_arr.astype(np.int8).tobytes())
        self._step_object.frombytes(codes.astype(np.int32).tobytes())
        self.total_steps += T
        self._update_contexts()

    def _settle_belief(self) -> None:
        """Integrate the belief over the last batch of steps, if that is still to do."""
        pending = self._pending_belief
        if pending is None:
            return
        self._pending_belief = None
        assert self.belief is not None
        lazy, object_list, first_seen = pending
        cfg = self.belief.config
        mixed: list[FloatArray] = []
        mixed_span = (0, [0] * len(object_list), 0)
        for n, (i, keys, codes, first) in enumerate(lazy):
            span = self._belief_span(len(keys), first, object_list, first_seen)
            counts = self._belief_batch(i, keys, codes, object_list, span)
            if not cfg.mixture:
                continue
            # the histories' keys all end at the batch's last step; the shortest one's (the
            # first, i == 0) covers every step at which the mixture adds evidence
            if n == 0:
                mixed = [np.full(len(n_key), 1.0 / self.n_sensors) for n_key, _ in counts]
                mixed_span = span
            for q, (n_key, n_pair) in zip(mixed, counts, strict=True):
                tail = q[len(q) - len(n_key) :]
                tail[:] = (n_key + cfg.prior * tail) / (n_pair + cfg.prior)
        if mixed:
            steps, starts, cut = mixed_span
            liks = [q[max(0, start - cut) :] for q, start in zip(mixed, starts, strict=True)]
            self.belief.observe_many(len(self.histories), steps, liks)

    def _belief_span(
        self, n: int, first: int, object_list: list[str], first_seen: dict[str, int]
    ) -> tuple[int, list[int], int]:
        """Of a batch's ``n`` keyed steps (from the stretch's step ``first``): how many add
        evidence, where each object's evidence starts, and how many the belief need not read
        (a window belief reads only the last ``window``)."""
        assert self.belief is not None
        starts = [
            max(0, first_seen[label] - first) if label in first_seen else 0 for label in object_list
        ]
        # steps before any object existed add no evidence (as in the incremental step)
        steps = max(max(0, n - start) for start in starts)
        cfg = self.belief.config
        cut = max(0, n - cfg.window) if cfg.method == "window" else 0
        return steps, starts, cut

    def _belief_batch(
        self,
        index: int,
        keys: IntArray,
        codes: IntArray,
        object_list: list[str],
        span: tuple[int, list[int], int],
    ) -> list[tuple[IntArray, IntArray]]:
        """Predictive p_o^h of every step of a batch already counted: the counts before each
        step are the counts now less that step's and later ones of the batch.  Returns those
        counts per object, N_o(s', a, c^h) and N_o(a, c^h), of the steps the belief reads."""
        assert self.belief is not None
        steps, starts, cut = span
        # a window belief reads only the last `window` likelihoods: the counts before each of
        # those steps are the counts now less that step's and later ones, all in the tail
        keys = keys[cut:]
        codes = codes[cut:]
        pairs = keys // self.n_sensors
        order_k = np.argsort(keys, kind="stable")
        order_p = np.argsort(pairs, kind="stable")
        liks: list[FloatArray] = []
        counts: list[tuple[IntArray, IntArray]] = []
        for o, label in enumerate(object_list):
            tab = self.object_counts[label]
            is_o = (codes == o).astype(np.int64)
            n_key = tab.smc.get_many(keys)[:, 0] - _from_here(keys, is_o, order_k)
            n_pair = tab.pair_n_many(pairs) - _from_here(pairs, is_o, order_p)
            lik = np.zeros(len(keys), dtype=np.float64)
            np.divide(n_key, n_pair, out=lik, where=n_pair > 0)
            liks.append(lik[max(0, starts[o] - cut) :])
            counts.append((n_key, n_pair))
        self.belief.observe_many(index, steps, liks)
        return counts

    def _check_range(self, name: str, arr: IntArray, n: int) -> None:
        if len(arr) and (np.min(arr) < 0 or np.max(arr) >= n):
            bad = arr[(arr < 0) | (arr >= n)][0]
            raise ValueError(f"{name} {int(bad)} out of range; allowed: 0..{n - 1}")

    def _flags(self, name: str, values: Iterable[int] | None, T: int) -> IntArray:
        if values is None:
            return np.zeros(T, dtype=np.int64)
        arr = np.asarray(values, dtype=np.int64).reshape(-1)
        if len(arr) != T:
            raise ValueError(f"{T} steps but {len(arr)} {name}")
        if len(arr) and (np.min(arr) < 0 or np.max(arr) > 1):
            raise ValueError(f"{name} must be 0 or 1 per step (a step takes at most one)")
        return arr

    def _object_codes(self, labels: list[str | None]) -> tuple[IntArray, list[str]]:
        known = {label: i for i, label in enumerate(self.object_counts)}
        new: list[str] = []
        codes = np.empty(len(labels), dtype=np.int64)
        for k, label in enumerate(labels):
            if label is None:
                codes[k] = -1
                continue
            code = known.get(label)
            if code is None:
                _check_label(label)
                code = known[label] = len(known)
                new.append(label)
            codes[k] = code
        return codes, new

    # -- queries --------------------------------------------------------------------------
    def _index(self, h: int) -> int:
        try:
            return self.histories.index(h)
        except ValueError:
            raise ValueError(
                f"history length {h!r} is not modelled; allowed: {list(self.histories)}"
            ) from None

    def _table(self, obj: str | None) -> SMCCounts | None:
        if obj is None:
            return self.counts
        return self.object_counts.get(obj)

    def context(self, h: int) -> int | None:
        """The code of the current context c^h(t), or None while it does not exist."""
        return self._ctx[self._index(h)]

    def _pair(self, h: int, a: int, obj: str | None) -> tuple[SMCCounts, int] | None:
        """The counts of ``obj`` (None: of every object) and the index of (a, c^h(t)) in them;
        None while there is no context c^h(t) or no counts of ``obj``.  ``h`` and ``a`` are
        checked."""
        i = self._index(h)
        a = _check_int("action", a, 0, self.n_actions - 1)
        table = self._table(obj)
        if self._ctx[i] is None or table is None:
            return None
        return table, self._bases[i] + a

    def p(self, h: int, a: int, s_next: int, obj: str | None = None) -> float:
        """p^h(s_next | a, c^h(t)) in the current context (eq. 1); 0.0 if never seen."""
        found = self._pair(h, a, obj)
        s_next = _check_int("sensor value", s_next, 0, self.n_sensors - 1)
        if found is None:
            return 0.0
        table, pair = found
        n_pair = table.pair(pair)[0]
        if n_pair == 0:
            return 0.0
        return table.smc.get(pair * self.n_sensors + s_next)[0] / n_pair

    def _pair_ratio(self, h: int, a: int, column: int, obj: str | None) -> float:
        found = self._pair(h, a, obj)
        if found is None:
            return 0.0
        n, r, p = found[0].pair(found[1])
        if n == 0:
            return 0.0
        return (r if column == 1 else p) / n

    def p_reward(self, h: int, a: int, obj: str | None = None) -> float:
        """sum_s p_reward^h(s | a, c^h(t)) (eq. 2) in the current context."""
        return self._pair_ratio(h, a, 1, obj)

    def p_penalty(self, h: int, a: int, obj: str | None = None) -> float:
        """sum_s p_penalty^h(s | a, c^h(t)) in the current context."""
        return self._pair_ratio(h, a, 2, obj)

    def count(self, h: int, a: int, s_next: int | None = None, obj: str | None = None) -> int:
        """N(s_next, a, c^h(t)), or N(a, c^h(t)) when ``s_next`` is None."""
        found = self._pair(h, a, obj)
        if s_next is not None:
            s_next = _check_int("sensor value", s_next, 0, self.n_sensors - 1)
        if found is None:
            return 0
        table, pair = found
        if s_next is None:
            return table.pair(pair)[0]
        return table.smc.get(pair * self.n_sensors + s_next)[0]

    def p_mixture(self, a: int, s_next: int, obj: str | None = None, prior: float = 2.0) -> float:
        """p(s_next | a, c(t)) mixed over every history length by hierarchical shrinkage.

        From the uniform 1/S up through the history lengths, shortest first:
        ``q^h = (N(s_next, a, c^h) + prior * q^{h-1}) / (N(a, c^h) + prior)``. A context
        seen often speaks for itself, a rare or new one borrows from the shorter ones (the
        Dirichlet-prior form of PPM-style backoff: no escape counts, one setting), and the
        result is never 0, so its log-loss is finite where a single h has never seen the
        context."""
        if not prior > 0:
            raise ValueError(f"prior {prior!r}; allowed: a number > 0")
        q = 1.0 / self.n_sensors
        for h in sorted(self.histories):
            n = self.count(h, a, None, obj)
            q = (self.count(h, a, s_next, obj) + prior * q) / (n + prior)
        return q

    def last_step(self) -> tuple[int, int] | None:
        """(a(t-1), s(t)) of the latest step of the episode; None before its first step."""
        if not self._actions:
            return None
        return self._actions[-1], self._sensors[-1]

    def object_predictions(
        self, h: int, after: tuple[int, int] | None = None
    ) -> tuple[FloatArray, npt.NDArray[np.bool_]] | None:
        """Every object's SMC prediction at history length ``h``: ``p[o, a, s']`` =
        p_o^h(s' | a, c^h) and ``seen[o, a]`` = N_o(a, c^h) > 0 (p is 0 where not), objects in
        the order of :attr:`object_labels`; for the current context c^h(t), or, with
        ``after`` = (a, s'), for the context c^h(t+1) that a(t) = a and s(t+1) = s' would give
        (read only: a context never counted has no counts).  None while c^h(t) does not exist.
        """
        i = self._index(h)
        ctx = self._ctx[i]
        if ctx is None:
            return None
        A, S = self.n_actions, self.n_sensors
        if after is None:
            base: int | None = self._bases[i]
            if i in self._unkeyed:
                base = None
        else:
            a, s_next = after
            s_mod, a_mod, s_high, _ = self._radix[i]
            nxt = s_next + S * (ctx % s_high % s_mod) + s_high * (a + A * (ctx // s_high % a_mod))
            contexts = self.contexts[i]
            if contexts is None:
                base = self.keys.pair_base(i, nxt)
            else:
                found = contexts.find(contexts.code_words(nxt))
                base = None if found is None else self.keys.pair_base(i, found)
        tables = list(self.object_counts.values())
        p = np.zeros((len(tables), A, S), dtype=np.float64)
        seen = np.zeros((len(tables), A), dtype=np.bool_)
        if base is None or base < 0:
            return p, seen
        pairs = np.arange(base, base + A, dtype=np.int64)
        keys = (pairs[:, None] * S + np.arange(S, dtype=np.int64)).reshape(-1)
        for o, tab in enumerate(tables):
            n_pair = tab.pair_n_many(pairs)
            n_key = tab.smc.get_many(keys)[:, 0].reshape(A, S)
            seen[o] = n_pair > 0
            np.divide(n_key, n_pair[:, None], out=p[o], where=seen[o][:, None])
        return p, seen

    def stats(self, allowed: Sequence[bool] | None = None) -> ContextStats:
        """Counts of the current context for every h that has one, for the strategies."""
        if allowed is not None:
            mask = [bool(x) for x in allowed]
            if len(mask) != self.n_actions:
                raise ValueError(
                    f"action mask of length {len(mask)}; allowed: {self.n_actions} booleans"
                )
            if not any(mask):
                raise ValueError("action mask allows no action; allowed: at least one True")
            return self._context_stats(mask)
        if self._stats is None:
            self._stats = self._context_stats(self._all_allowed)
        return self._stats

    def _context_stats(self, allowed: list[bool]) -> ContextStats:
        rows, feedback, zeros = self.counts.rows()
        bases = self._bases
        # the rows as new lists (later steps change the counts); a tuple of zeros where none
        n: list[Sequence[int]] = []
        shards, mod, chunks, A = rows.shards, rows.mod, rows.chunks, self.n_actions
        for base in bases:  # (Rows.get, inlined: the hot path of every decision)
            i = shards[base % mod].get(base)
            if i is None:
                n.append(zeros)
            else:
                at = (i & LOW) * A
                n.append(chunks[i >> SHIFT][at : at + A].tolist())
        if not feedback:
            none = [zeros] * len(bases)
            return ContextStats(self._present, n, none, none, allowed, False)
        r: list[Sequence[int]] = []
        p: list[Sequence[int]] = []
        some = False
        for base in bases:
            fb = feedback.get(base)
            if fb is None:
                r.append(zeros)
                p.append(zeros)
            else:
                r.append(fb[:A])
                p.append(fb[A:])
                some = True
        return ContextStats(self._present, n, r, p, allowed, some)

    def untried(self) -> set[int]:
        """Actions a with N(a, c^h(t)) = 0 for some h whose context exists."""
        return {a for a, untried in enumerate(self.stats().untried()) if untried}

    def select(
        self,
        rng: np.random.Generator,
        strategy: Strategy | None = None,
        allowed: Sequence[bool] | None = None,
    ) -> Decision:
        """Choose a(t) in the current context (Fig. 2 by default); see :mod:`selection`."""
        self._require_episode()
        chosen = strategy if strategy is not None else self.strategy
        return chosen.choose(self.stats(allowed), rng)

    def n_smcs(self, h: int, obj: str | None = None) -> int:
        """Number of distinct (c^h, a, s_next) observed."""
        i = self._index(h)
        table = self._table(obj)
        if table is None:
            return 0
        lo = self.keys.offsets[i] * self.n_sensors
        hi = lo + self.keys.slots[i] * self.n_actions * self.n_sensors
        return table.smc.count_range(lo, hi)

    def n_contexts(self, h: int, obj: str | None = None) -> int:
        """Number of distinct contexts c^h met (with at least one action tried)."""
        i = self._index(h)
        table = self._table(obj)
        if table is None:
            return 0
        lo = self.keys.offsets[i]
        return table.n_contexts(lo, lo + self.keys.slots[i] * self.n_actions)

    def possible_smcs(self, h: int) -> int:
        """Number of possible (c^h, a, s_next): S**(h+2) * A**(h+1)."""
        return self.keys.n_contexts[self._index(h)] * self.n_actions * self.n_sensors

    def smc_table(self, h: int, obj: str | None = None) -> dict[str, npt.NDArray[Any]]:
        """All SMCs of one history length, decoded: context code, a, s_next, n, reward, penalty
        (in the order of their keys)."""
        i = self._index(h)
        table = self._table(obj)
        S, A = self.n_sensors, self.n_actions
        if table is None:
            empty = np.empty(0, dtype=np.int64)
            return {k: empty for k in ("context", "a", "s_next", "n", "reward", "penalty")}
        keys, vals = table.smc.arrays()
        lo = self.keys.offsets[i] * S
        hi = lo + self.keys.slots[i] * A * S
        a_, b_ = keys.searchsorted([lo, hi])
        k = keys[a_:b_] - lo
        v = vals[a_:b_]
        contexts = self.contexts[i]
        ids = k // (S * A)
        return {  # the codes of a hashed length as Python ints (they pass int64)
            "context": ids if contexts is None else contexts.codes(ids),
            "a": (k // S) % A,
            "s_next": k % S,
            "n": v[:, 0],
            "reward": v[:, 1],
            "penalty": v[:, 2],
        }

    def decode_context(self, h: int, ctx: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """(s(t), ..., s(t-h)) and (a(t-1), ..., a(t-h)) of a context code."""
        S, A = self.n_sensors, self.n_actions
        sensors = []
        for _ in range(h + 1):
            sensors.append(ctx % S)
            ctx //= S
        actions = []
        for _ in range(h):
            actions.append(ctx % A)
            ctx //= A
        return tuple(sensors), tuple(actions)

    def belief_values(self, h: int | str) -> dict[str, float]:
        """Belief per object at history length h, normalised across objects; ``h`` =
        ``"mix"`` (:data:`MIX`): the belief over the history lengths mixed (a
        :class:`BeliefConfig` with ``mixture=True``)."""
        if self.belief is None:
            return {}
        if h == MIX:
            if not self.belief.config.mixture:
                raise ValueError(
                    "belief 'mix' is not kept: the model's BeliefConfig has mixture=False; "
                    f"allowed: {list(self.histories)}"
                )
            index = len(self.histories)
        elif isinstance(h, str):
            allowed = f"{list(self.histories)}{' or mix' if self.belief.config.mixture else ''}"
            raise ValueError(f"belief {h!r}; allowed: a history length of {allowed}")
        else:
            index = self._index(h)
        self._settle_belief()
        return self.belief.values(index)

    @property
    def mixture_belief(self) -> bool:
        """Whether the model keeps the belief over the history lengths mixed."""
        return self.belief is not None and self.belief.config.mixture

    @property
    def object_labels(self) -> tuple[str, ...]:
        return tuple(self.object_counts)

    def nbytes(self) -> int:
        """Bytes held by all count arrays (union and per object)."""
        tables = [self.counts, *self.object_counts.values()]
        return sum(t.nbytes() for t in tables)

    def episode(self) -> dict[str, list[Any]]:
        """The current episode so far: sensors s(0..t), actions, feedback and object per step."""
        labels = self.object_labels
        return {
            "sensors": self._sensors.tolist(),
            "actions": self._actions.tolist(),
            "rewarded": self._rewarded.tolist(),
            "penalized": self._penalized.tolist(),
            "objects": [None if c < 0 else labels[c] for c in self._step_object],
        }

    # -- snapshot -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to rebuild this model exactly (arrays and plain values)."""
        self._settle_belief()
        tables: dict[str, Any] = {}
        for name, tab in (("", self.counts), *self.object_counts.items()):
            tables[name] = {"smc": tab.smc.state()}
        return {
            "n_actions": self.n_actions,
            "n_sensors": self.n_sensors,
            "histories": list(self.histories),
            "belief_config": None
            if self.belief_config is None
            else {
                "method": self.belief_config.method,
                "window": self.belief_config.window,
                "decay": self.belief_config.decay,
                "epsilon": self.belief_config.epsilon,
                "mixture": self.belief_config.mixture,
                "prior": self.belief_config.prior,
                "hazard": self.belief_config.hazard,
            },
            "tables": tables,
            "contexts": {
                str(h): contexts.state()
                for h, contexts in zip(self.histories, self.contexts, strict=True)
                if contexts is not None
            },
            "objects": list(self.object_counts),
            "belief": None if self.belief is None else self.belief.state(),
            "episodes": self.episodes,
            "total_steps": self.total_steps,
            "episode": self.episode(),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], strategy: Strategy | None = None) -> SMCModel:
        cfg = state["belief_config"]
        model = cls(
            state["n_actions"],
            state["n_sensors"],
            state["histories"],
            strategy=strategy,
            belief=None if cfg is None else BeliefConfig(**cfg),
        )
        tables = state["tables"]

        def load(entry: dict[str, Any]) -> SMCCounts:
            return SMCCounts.from_state(model.n_actions, model.n_sensors, *entry["smc"])

        model.counts = load(tables[""])
        for h, (ids, words) in state.get("contexts", {}).items():
            contexts = model.contexts[model._index(int(h))]
            if contexts is None:
                raise ValueError(f"a state with context ids for history length {h}, not hashed")
            contexts.load(ids, words)
        model.object_counts = {label: load(tables[label]) for label in state["objects"]}
        model._object_ids = {label: i for i, label in enumerate(model.object_counts)}
        if model.belief is not None:
            if state["belief"] is not None:
                model.belief.load_state(state["belief"])
            else:  # a state without one (saved with another belief, or none): start afresh
                for label in model.object_counts:
                    model.belief.add_object(label)
        model.episodes = int(state["episodes"])
        model.total_steps = int(state["total_steps"])
        ep = state["episode"]
        model._sensors = array("i", ep["sensors"])
        model._actions = array("i", ep["actions"])
        model._rewarded = array("b", ep["rewarded"])
        model._penalized = array("b", ep["penalized"])
        model._step_object = array(
            "i", [-1 if x is None else model._object_index(x) for x in ep["objects"]]
        )
        if model._sensors:
            model._update_contexts()
        return model


def _occurrences(keys: IntArray) -> IntArray:
    """Per position, how often its key occurs in ``keys``."""
    if not len(keys):
        return np.zeros(0, dtype=np.int64)
    _, inverse, n = np.unique(keys, return_inverse=True, return_counts=True)
    out: IntArray = n[inverse.reshape(-1)]
    return out


def _from_here(keys: IntArray, flags: IntArray, order: IntArray) -> IntArray:
    """For each position i, the sum of ``flags[j]`` over j >= i with ``keys[j] == keys[i]``
    (``order``: a stable argsort of ``keys``)."""
    sk = keys[order]
    sf = flags[order]
    incl = np.cumsum(sf)
    ends = np.concatenate((sk[1:] != sk[:-1], [True]))
    group_last = np.minimum.accumulate(np.where(ends, np.arange(len(sk)), len(sk))[::-1])[::-1]
    out = np.empty(len(keys), dtype=np.int64)
    out[order] = incl[group_last] - incl + sf
    return out
