"""The planner on the contingency counts: its values are the learnt MDP's (exact value
iteration), it learns in the fold from the events, and a refold or a snapshot decides alike."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sct_model import Fold, strategy
from sct_model.events import ObsEvent, RewardEvent, RunEvent
from sct_model.planning import ContingencyMDP, ContingencyPlanner

# a hand-built MDP: 3 states, 2 actions; per (x, a) the successors with their counts and the
# rewards of those steps (so the empirical model is exactly P and R below)
STEPS: dict[tuple[int, int], list[tuple[int, int, float]]] = {
    (0, 0): [(1, 3, 0.0), (2, 1, 1.0)],  # 3 times to 1 (reward 0), once to 2 (reward 1)
    (0, 1): [(0, 2, 0.5)],
    (1, 0): [(2, 1, 0.0), (0, 1, -1.0)],
    (1, 1): [(1, 4, 0.25)],
    (2, 0): [(0, 1, 2.0)],
    (2, 1): [(2, 1, 0.0), (1, 1, 0.0)],
}


def _mdp(**kwargs: float) -> ContingencyMDP:
    mdp = ContingencyMDP(2, **kwargs)
    # interleave the observations so no (x, a) is learnt all at once
    rows = [[(x, a, r, y) for y, c, r in outs for _ in range(c)] for (x, a), outs in STEPS.items()]
    for batch in itertools.zip_longest(*rows):
        for item in batch:
            if item is not None:
                mdp.observe(*item)
    return mdp


def _exact(gamma: float, prior: float = 0.0, v0: float = 0.0) -> np.ndarray:
    """Value iteration in numpy on the same equations, to convergence: Q[x, a]."""
    n = np.zeros((3, 2))
    r = np.zeros((3, 2))
    p = np.zeros((3, 2, 3))
    for (x, a), outs in STEPS.items():
        for y, c, rew in outs:
            n[x, a] += c
            r[x, a] += c * rew
            p[x, a, y] += c
    q = np.zeros((3, 2))
    for _ in range(10_000):
        v = q.max(axis=1)
        new = (r + prior * v0 + gamma * p @ v) / (n + prior)
        if np.max(np.abs(new - q)) < 1e-14:
            return new
        q = new
    raise AssertionError("no convergence")


def _q(mdp: ContingencyMDP) -> np.ndarray:
    return np.array([mdp.q[x] for x in range(3)])


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.9])
def test_value_iteration_on_the_counts_gives_the_exact_values(gamma: float) -> None:
    mdp = _mdp(gamma=gamma, prior=0.0)
    mdp.solve()
    np.testing.assert_allclose(_q(mdp), _exact(gamma), atol=1e-10)
    # V(x) = max_a Q(x, a)
    assert all(mdp.v[x] == max(mdp.q[x]) for x in range(3))


def test_the_values_of_a_fixed_policy_match_the_closed_form() -> None:
    # gamma 0.9, prior 0: the greedy policy of the exact values, and V = (I - gamma P)^-1 R
    gamma = 0.9
    mdp = _mdp(gamma=gamma, prior=0.0)
    mdp.solve()
    q = _exact(gamma)
    policy = q.argmax(axis=1)
    p = np.zeros((3, 3))
    r = np.zeros(3)
    for x in range(3):
        outs = STEPS[(x, int(policy[x]))]
        total = sum(c for _, c, _ in outs)
        for y, c, rew in outs:
            p[x, y] += c / total
            r[x] += c * rew / total
    v = np.linalg.solve(np.eye(3) - gamma * p, r)
    np.testing.assert_allclose([mdp.v[x] for x in range(3)], v, atol=1e-10)


def test_smoothing_leads_the_pseudo_counts_to_the_value_of_the_unknown() -> None:
    mdp = _mdp(gamma=0.8, prior=1.5, optimism=0.7)
    mdp.solve()
    np.testing.assert_allclose(_q(mdp), _exact(0.8, prior=1.5, v0=0.7), atol=1e-10)
    assert mdp.backup(2, 0) == pytest.approx((2.0 + 1.5 * 0.7 + 0.8 * mdp.v[0]) / (1 + 1.5))


def test_prioritised_sweeps_reach_the_same_values() -> None:
    mdp = _mdp(gamma=0.9, prior=0.0, theta=1e-13)
    while mdp.sweep(1000):
        pass
    np.testing.assert_allclose(_q(mdp), _exact(0.9), atol=1e-9)
    # a bounded budget does at most that many backups
    fresh = ContingencyMDP(2, gamma=0.9, prior=0.0)
    fresh.observe(0, 0, 1.0, 1)
    fresh.observe(1, 0, 1.0, 0)
    assert fresh.sweep(1) <= 1


def test_an_untried_action_is_worth_the_optimism() -> None:
    mdp = ContingencyMDP(3, gamma=0.5, optimism=0.25)
    mdp.observe(0, 1, -1.0, 0)
    assert mdp.q[0][0] == mdp.q[0][2] == 0.25 and mdp.q[0][1] < 0.25


def test_names_carry_the_settings_and_refuse_bad_ones() -> None:
    p = strategy("planner:gamma=0.5")
    assert isinstance(p, ContingencyPlanner)
    assert p.name == "planner:arm=1,epsilon=0,gamma=0.5,h=2,optimism=0,prior=1,sweeps=20"
    assert strategy(p.name).name == p.name
    for bad, says in [("planner:arm=2", "arm"), ("planner:sweeps=1.5", "sweeps"),
                      ("planner:gamma=1", "allowed"), ("planner:h=0", "history")]:  # fmt: skip
        with pytest.raises(ValueError, match=says):
            strategy(bad)


def _play(fold: Fold, steps: int, name: str, start: int = 0, run: bool = True) -> list[int]:
    """Readings 0/1: action 0 turns the reading over, action 1 is rewarded when it is 1 (and
    punished when it is 0); the actions taken."""
    if run:
        fold.apply(RunEvent(run="r", agent="a", world="w", n_actions=2, n_sensors=2,
                            histories=(1, 2), seed=3, config={"strategy": name}))  # fmt: skip
        fold.apply(ObsEvent(run="r", agent="a", t=0, s=0))
    s = 0 if start == 0 else _reading(fold)
    taken = []
    for t in range(start, start + steps):
        action = fold.act("r", "a")
        taken.append(action.a)
        if action.a == 1:
            fold.apply(RewardEvent(run="r", agent="a", t=t, value=1 if s == 1 else -1))
        else:
            s = 1 - s
        fold.apply(ObsEvent(run="r", agent="a", t=t + 1, s=s))
    return taken


def _reading(fold: Fold) -> int:
    model = fold.state("r", "a").model
    return int(model.episode()["sensors"][-1])


def test_the_planner_learns_in_the_fold_and_a_refold_decides_alike() -> None:
    name = "planner:gamma=0.9,epsilon=0.05,optimism=10"
    events: list[object] = []
    recorder = Fold()
    original = recorder.apply

    def keep(event: object) -> bool:
        events.append(event)
        return original(event)  # type: ignore[arg-type]

    recorder.apply = keep  # type: ignore[method-assign]
    taken = _play(recorder, 400, name)
    # optimism (v0 = 1 / (1 - gamma)) tries pressing everywhere: it presses where pressing
    # pays (every step once the reading is 1), not only after two turns
    assert sum(taken[-100:]) > 85
    checker = Fold(verify=True)
    for event in events:
        checker.apply(event)  # type: ignore[arg-type]
    stats = checker.verify_stats()
    assert stats["decisions"] == 400 and stats["share"] == 1.0


def test_without_arm_state_its_counts_are_the_models_own() -> None:
    fold = Fold()
    _play(fold, 200, "planner:arm=0,h=2,epsilon=0.2")
    state = fold.state("r", "a")
    planner = state.strategy
    assert isinstance(planner, ContingencyPlanner) and planner.mdp is not None
    model = state.model
    fold.act("r", "a")  # counts the last step in
    ctx = model.context(2)
    assert ctx is not None
    assert planner.mdp.n[ctx] == [model.count(2, a) for a in range(2)]
    reward = [model.p_reward(2, a) - model.p_penalty(2, a) for a in range(2)]
    assert [r / n if n else 0.0 for r, n in zip(planner.mdp.reward[ctx], planner.mdp.n[ctx],
                                                strict=True)] == pytest.approx(reward)  # fmt: skip


def test_a_fold_restored_from_a_snapshot_plans_as_the_whole_fold() -> None:
    name = "planner:gamma=0.9,epsilon=0.1,sweeps=3"
    whole = Fold()
    taken = _play(whole, 300, name)
    half = Fold()
    first = _play(half, 150, name)
    restored = half.copy()
    a, b = half.state("r", "a").strategy, restored.state("r", "a").strategy
    assert isinstance(a, ContingencyPlanner) and isinstance(b, ContingencyPlanner)
    assert b is not a and a.mdp is not None and b.mdp is not None and b.mdp.q == a.mdp.q
    rest = _play(restored, 150, name, start=150, run=False)
    assert first + rest == taken


def test_q_learning_with_arm_state_keeps_one_row_per_mask() -> None:
    from sct_model import ContextStats
    from sct_model.baselines import QLearning

    q = strategy("qlearning:alpha=0.5,epsilon=0,h=1,arm=1")
    assert isinstance(q, QLearning) and q.name.endswith(",h=1,arm=1")
    assert strategy("qlearning:h=1").name.endswith(",h=1")  # the old names are unchanged
    rng = np.random.default_rng(0)
    rows = ([[1, 1, 1]], [[0, 0, 0]], [[0, 0, 0]])
    for mask in ([True, True, False], [False, True, True]):
        q._current = 5  # the same context c^1, another arm state
        q.choose(ContextStats((1,), *rows, mask), rng)
    assert sorted(q.q) == [5 << 3 | 0b011, 5 << 3 | 0b110]


def test_without_optimism_a_lookahead_can_settle_in_a_loop_that_pays_less() -> None:
    # gamma 0.9, v0 = 0: once turning twice and pressing pays, pressing in the other contexts
    # is never tried (it is worth 0, the loop more); v0 = 10 tries it and presses every step
    locked = _play(Fold(), 400, "planner:gamma=0.9,epsilon=0.05,optimism=0")
    free = _play(Fold(), 400, "planner:gamma=0.9,epsilon=0.05,optimism=10")
    assert sum(locked[-100:]) < 50 < 85 < sum(free[-100:])
