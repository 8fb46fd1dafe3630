"""Action selection: every branch of the decision schema (Fig. 2, II-C) and the others."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from sct_model import SMCModel
from sct_model.selection import (
    ContextStats,
    DecisionSchema,
    HierarchicalReward,
    MixtureSchema,
    RandomExploration,
    strategy,
)


def stats(
    n: list[list[int]],
    r: list[list[int]],
    p: list[list[int]],
    hs: tuple[int, ...] = (1, 2),
    allowed: list[bool] | None = None,
) -> ContextStats:
    a = len(n[0]) if n else 4
    mask = np.ones(a, dtype=bool) if allowed is None else np.array(allowed)
    return ContextStats(
        hs,
        np.array(n, dtype=np.int64).reshape(len(hs), a),
        np.array(r, dtype=np.int64).reshape(len(hs), a),
        np.array(p, dtype=np.int64).reshape(len(hs), a),
        mask,
    )


def choices(st: ContextStats, n: int = 400, strat: object = None) -> Counter[tuple[int, str]]:
    s = DecisionSchema() if strat is None else strat
    out: Counter[tuple[int, str]] = Counter()
    for seed in range(n):
        d = s.choose(st, np.random.default_rng(seed))  # type: ignore[attr-defined]
        out[(d.action, d.mode)] += 1
    return out


def test_untried_is_the_union_over_history_lengths() -> None:
    # action 1 untried at h=1 only, action 3 untried at h=2 only; 0 and 2 tried everywhere
    st = stats([[2, 0, 5, 1], [1, 1, 2, 0]], [[2, 0, 5, 1], [1, 1, 2, 0]], [[0] * 4, [0] * 4])
    got = choices(st)
    assert set(got) == {(1, "explore"), (3, "explore")}
    assert min(got.values()) > 150  # uniform between the two


def test_reward_argmax_with_random_ties() -> None:
    # p_reward per h: action 0: max(1/2, 0) ; action 1: max(0, 1/2) ; action 2: 1/4 ; action 3: 0
    st = stats([[2, 2, 4, 2], [2, 2, 4, 2]], [[1, 0, 1, 0], [0, 1, 1, 0]], [[0] * 4, [0] * 4])
    got = choices(st)
    assert set(got) == {(0, "reward"), (1, "reward")}
    assert min(got.values()) > 150


def test_penalty_weighted_sampling_never_chooses_a_definite_punishment() -> None:
    # no rewards; weights max_h(1 - p_penalty): a0: max(0, 0)=0, a1: max(.5, 0)=.5, a2: 1, a3: 1
    st = stats([[2, 2, 2, 2], [1, 1, 1, 1]], [[0] * 4, [0] * 4], [[2, 1, 0, 0], [1, 1, 0, 1]])
    got = choices(st, 2000)
    assert all(mode == "penalty" for _, mode in got)
    assert got[(0, "penalty")] == 0
    f1, f2, f3 = (got[(a, "penalty")] / 2000 for a in (1, 2, 3))
    assert f1 == pytest.approx(0.2, abs=0.04)
    assert f2 == pytest.approx(0.4, abs=0.05)
    assert f3 == pytest.approx(0.4, abs=0.05)


def test_all_weights_zero_is_uniform() -> None:
    st = stats([[1, 1, 1, 1], [1, 1, 1, 1]], [[0] * 4, [0] * 4], [[1, 1, 1, 1], [1, 1, 1, 1]])
    got = choices(st, 800)
    assert {a for a, _ in got} == {0, 1, 2, 3}
    assert all(mode == "penalty" for _, mode in got)
    assert min(got.values()) > 150


def test_no_context_yet_is_uniform_exploration() -> None:
    m = SMCModel(4, 5)
    m.reset(0)
    got = Counter(m.select(np.random.default_rng(s)) for s in range(400))
    assert {d.mode for d in got} == {"explore"}
    assert {d.action for d in got} == {0, 1, 2, 3}


def test_action_mask_is_honoured() -> None:
    st = stats(
        [[0, 0, 0, 0], [0, 0, 0, 0]],
        [[0] * 4, [0] * 4],
        [[0] * 4, [0] * 4],
        allowed=[False, True, False, True],
    )
    assert {a for a, _ in choices(st)} == {1, 3}
    m = SMCModel(4, 5)
    m.reset(0)
    with pytest.raises(ValueError, match="allows no action"):
        m.select(np.random.default_rng(0), allowed=[False] * 4)


def test_hierarchical_prefers_the_longest_history_with_a_reward() -> None:
    # h=3 rewards action 2; h=1 rewards action 0 more strongly: h=3 wins
    st = stats(
        [[4, 4, 4, 4], [4, 4, 4, 4], [4, 4, 4, 4]],
        [[4, 0, 0, 0], [0] * 4, [0, 0, 1, 0]],
        [[0] * 4] * 3,
        hs=(1, 2, 3),
    )
    assert set(choices(st, 100, HierarchicalReward())) == {(2, "reward")}
    none = stats([[4] * 4] * 3, [[0] * 4] * 3, [[0] * 4] * 3, hs=(1, 2, 3))
    assert {m for _, m in choices(none, 100, HierarchicalReward())} == {"explore"}


def test_random_strategy_and_registry() -> None:
    st = stats([[9, 9, 9, 9], [9, 9, 9, 9]], [[9, 0, 0, 0]] * 2, [[0] * 4] * 2)
    assert {a for a, _ in choices(st, 400, RandomExploration())} == {0, 1, 2, 3}
    assert strategy("schema").name == "schema"
    allowed = (
        "allowed: active, count, hierarchical, mixture, planner, qlearning, random, sarsa, "
        "schema, ucb"
    )
    with pytest.raises(ValueError, match=allowed):
        strategy("greedy")


def test_same_seed_same_decisions() -> None:
    def run(seed: int) -> list[tuple[int, str]]:
        rng = np.random.default_rng(seed)
        m = SMCModel(4, 5, histories=(1,))
        m.reset(0)
        out = []
        for t in range(500):
            d = m.select(rng)
            out.append((d.action, d.mode))
            m.step(d.action, (t * 7 + d.action) % 5, reward=1 if d.action == 2 else 0)
        return out

    assert run(11) == run(11)
    assert run(11) != run(12)
    assert {mode for _, mode in run(11)} >= {"explore", "reward"}


def test_mixture_lets_a_context_seen_often_outvote_one_lucky_reward() -> None:
    # h=1: a0 50/100 rewarded, a1 10/100; h=2: a0 50/100, a1 1/1. The schema's max over h
    # takes a1 (1.0 > 0.5); the mixture: a1 -> (1 + 2 * 10/102) / 3 = 0.40 < a0's 0.50
    st = stats([[100, 100], [100, 1]], [[50, 10], [50, 1]], [[0, 0], [0, 0]])
    assert set(choices(st, 100)) == {(1, "reward")}
    assert set(choices(st, 100, MixtureSchema())) == {(0, "reward")}
    reward, _ = MixtureSchema().estimates(st)
    assert reward[1] == pytest.approx((1 + 2 * 10 / 102) / 3)
    assert reward[0] == pytest.approx((50 + 2 * 50 / 102) / 102)


def test_mixture_explores_and_avoids_penalties_as_the_schema_does() -> None:
    untried = stats([[2, 0, 5, 1], [1, 1, 2, 0]], [[0] * 4] * 2, [[0] * 4] * 2)
    assert set(choices(untried, 200, MixtureSchema())) == {(1, "explore"), (3, "explore")}
    # no rewards; penalties: a0 always punished (weight near 0), a2, a3 never
    st = stats([[50, 2, 2, 2], [50, 1, 1, 1]], [[0] * 4] * 2, [[50, 1, 0, 0], [50, 1, 0, 0]])
    got = choices(st, 2000, MixtureSchema())
    assert {m for _, m in got} == {"penalty"}
    _, penalty = MixtureSchema().estimates(st)
    weights = [1 - p for p in penalty]
    for a in range(4):
        assert got[(a, "penalty")] / 2000 == pytest.approx(weights[a] / sum(weights), abs=0.04)
    assert strategy("mixture").name == "mixture"
    assert strategy("mixture:prior=5").name == "mixture:prior=5"
    with pytest.raises(ValueError, match="prior"):
        strategy("mixture:prior=0")
