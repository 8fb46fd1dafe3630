"""Property tests: probabilities sum to 1, batch and incremental folds agree."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sct_model import BeliefConfig, SMCModel

episode = st.tuples(
    st.integers(1, 4),  # n_actions
    st.integers(1, 4),  # n_sensors
    st.lists(st.integers(0, 10_000), min_size=0, max_size=120),
    st.sets(st.integers(1, 4), min_size=1, max_size=3),
)


def make(
    n_a: int, n_s: int, raw: list[int]
) -> tuple[list[int], list[int], list[int], list[str | None]]:
    actions = [x % n_a for x in raw]
    sensors = [(x // 7) % n_s for x in raw]
    rewards = [(x // 3) % 3 - 1 for x in raw]
    objects: list[str | None] = [("can", "box", None)[(x // 11) % 3] for x in raw]
    return actions, sensors, rewards, objects


@settings(max_examples=60, deadline=None)
@given(episode)
def test_probabilities_sum_to_one_for_every_seen_pair(
    args: tuple[int, int, list[int], set[int]],
) -> None:
    n_a, n_s, raw, hs = args
    actions, sensors, rewards, objects = make(n_a, n_s, raw)
    m = SMCModel(n_a, n_s, tuple(hs))
    m.reset(0)
    for a, s, r, o in zip(actions, sensors, rewards, objects, strict=True):
        m.step(a, s, r, o)
    for h in hs:
        for obj in (None, "can", "box"):
            table = m.smc_table(h, obj)
            pairs = table["context"] * n_a + table["a"]
            for pair in np.unique(pairs):
                sel = pairs == pair
                total = table["n"][sel].sum()
                p = table["n"][sel] / total
                assert abs(p.sum() - 1.0) < 1e-12
                assert table["reward"][sel].sum() <= total


@settings(max_examples=60, deadline=None)
@given(episode, st.integers(0, 120))
def test_incremental_and_batch_folds_agree(
    args: tuple[int, int, list[int], set[int]], cut: int
) -> None:
    n_a, n_s, raw, hs = args
    actions, sensors, rewards, objects = make(n_a, n_s, raw)
    cut = min(cut, len(actions))
    inc = SMCModel(n_a, n_s, tuple(hs))
    bat = SMCModel(n_a, n_s, tuple(hs))
    inc.reset(0)
    bat.reset(0)
    for a, s, r, o in zip(actions, sensors, rewards, objects, strict=True):
        inc.step(a, s, r, o)
    rw = [1 if r == 1 else 0 for r in rewards]
    pn = [1 if r == -1 else 0 for r in rewards]
    bat.extend(actions[:cut], sensors[:cut], rw[:cut], pn[:cut], objects[:cut])
    bat.extend(actions[cut:], sensors[cut:], rw[cut:], pn[cut:], objects[cut:])
    assert inc.object_labels == bat.object_labels
    for h in hs:
        assert inc.context(h) == bat.context(h)
        for obj in (None, *inc.object_labels):
            x, y = inc.smc_table(h, obj), bat.smc_table(h, obj)
            assert all(np.array_equal(x[k], y[k]) for k in x)
        bi, bb = inc.belief_values(h), bat.belief_values(h)
        assert bi.keys() == bb.keys()
        assert all(abs(bi[k] - bb[k]) < 1e-9 for k in bi)
    assert inc.stats().n == bat.stats().n


mixture_configs = st.sampled_from(
    [
        BeliefConfig(mixture=True),
        BeliefConfig(window=3, mixture=True, prior=0.7),
        BeliefConfig(window=200, mixture=True),
        BeliefConfig("leaky", decay=0.6, mixture=True, prior=3.0),
    ]
)


@settings(max_examples=80, deadline=None)
@given(episode, st.lists(st.integers(0, 120), max_size=3), mixture_configs)
def test_mixture_belief_step_by_step_equals_batched(
    args: tuple[int, int, list[int], set[int]], cuts: list[int], config: BeliefConfig
) -> None:
    """The mixture belief (and every h's beside it) of a step-by-step fold equals that of
    batches cut anywhere: exactly for the window, up to rounding for the leaky integrator."""
    n_a, n_s, raw, hs = args
    actions, sensors, rewards, objects = make(n_a, n_s, raw)
    inc = SMCModel(n_a, n_s, tuple(hs), belief=config)
    bat = SMCModel(n_a, n_s, tuple(hs), belief=config)
    # two episodes: the belief starts afresh with the second, the counts go on
    half = len(actions) // 3
    rw = [1 if r == 1 else 0 for r in rewards]
    pn = [1 if r == -1 else 0 for r in rewards]
    for lo, hi in ((0, half), (half, len(actions))):
        inc.reset(lo % n_s)
        steps = zip(actions[lo:hi], sensors[lo:hi], rewards[lo:hi], objects[lo:hi], strict=True)
        for a, s, r, o in steps:
            inc.step(a, s, r, o)
        bat.reset(lo % n_s)
        edges = sorted({lo, hi, *(min(hi, lo + c) for c in cuts)})
        for x, y in itertools.pairwise(edges):
            bat.extend(actions[x:y], sensors[x:y], rw[x:y], pn[x:y], objects[x:y])
    assert inc.object_labels == bat.object_labels
    for h in (*hs, "mix"):
        bi, bb = inc.belief_values(h), bat.belief_values(h)
        assert bi.keys() == bb.keys()
        if config.method == "window":
            assert bi == bb
        else:
            assert all(abs(bi[k] - bb[k]) < 1e-9 for k in bi)


@settings(max_examples=40, deadline=None)
@given(episode)
def test_mixture_belief_is_the_window_of_p_mixture(
    args: tuple[int, int, list[int], set[int]],
) -> None:
    """The mixture row integrates SMCModel.p_mixture of each object, read before the step
    is counted, from the first step at which the shortest history's context exists."""
    n_a, n_s, raw, hs = args
    actions, sensors, rewards, objects = make(n_a, n_s, raw)
    config = BeliefConfig(window=7, mixture=True)
    m = SMCModel(n_a, n_s, tuple(hs), belief=config)
    m.reset(0)
    recent: dict[str, list[float]] = {}
    steps = 0
    for t, (a, s, r, o) in enumerate(zip(actions, sensors, rewards, objects, strict=True)):
        if o is not None and o not in recent:
            recent[o] = [math.log(config.epsilon)] * steps  # met late: the floor
        if recent and t >= min(hs):
            steps += 1
            for label, row in recent.items():
                row.append(math.log(config.epsilon + m.p_mixture(a, s, label)))
        m.step(a, s, r, o)
    got = m.belief_values("mix")
    if not recent:
        assert got == {}
        return
    if steps == 0:
        assert got == dict.fromkeys(recent, 1 / len(recent))
        return
    scores = {label: math.fsum(row[-config.window :]) for label, row in recent.items()}
    top = max(scores.values())
    w = {label: math.exp(x - top) for label, x in scores.items()}
    total = sum(w.values())
    assert got.keys() == w.keys()
    assert all(abs(got[k] - w[k] / total) < 1e-12 for k in got)
