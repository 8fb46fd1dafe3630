"""The baseline strategies: names that rebuild them, UCB from counts, TD learning in the fold."""

from __future__ import annotations

import numpy as np
import pytest

from sct_model import ContextStats, Fold, strategy
from sct_model.baselines import QLearning, UCBBandit
from sct_model.events import ObsEvent, RewardEvent, RunEvent


def test_names_carry_the_settings_and_rebuild_the_strategy() -> None:
    q = strategy("qlearning:alpha=0.3,epsilon=0.05")
    assert q.name == "qlearning:alpha=0.3,epsilon=0.05,gamma=0.9,h=2"
    assert strategy(q.name).name == q.name
    assert strategy("ucb").name == "ucb:c=0.5,h=2"
    assert strategy("sarsa:h=1").name.startswith("sarsa:")
    for bad, says in [
        ("qlearning:alpha", "key=number"),
        ("qlearning:speed=2", "no such setting"),
        ("qlearning:alpha=2", "allowed"),
        ("nope:alpha=1", "unknown strategy"),
        ("ucb:h=1.5", "history length"),
    ]:
        with pytest.raises(ValueError, match=says):
            strategy(bad)


def _stats(n: list[int], r: list[int], p: list[int]) -> ContextStats:
    return ContextStats((1, 2), [n, n], [r, r], [p, p], [True] * len(n))


def test_ucb_tries_untried_actions_then_the_best_upper_bound() -> None:
    rng = np.random.default_rng(0)
    ucb = UCBBandit(c=0.0)
    assert ucb.choose(_stats([3, 0, 2], [0, 0, 0], [0, 0, 0]), rng).action == 1
    decision = ucb.choose(_stats([4, 4, 4], [1, 3, 0], [0, 0, 0]), rng)
    assert decision == (1, "reward")
    assert ucb.choose(_stats([4, 4, 4], [0, 0, 0], [4, 0, 4]), rng).action == 1
    wide = UCBBandit(c=5.0)  # the bonus of a rarely tried action wins
    assert wide.choose(_stats([100, 100, 1], [60, 0, 0], [0, 0, 0]), rng).action == 2


def _play(fold: Fold, steps: int) -> list[int]:
    """A one-reading world: action 1 is rewarded, the others not (gamma 0: a bandit whose
    contexts are the last action); the actions taken."""
    config = {"strategy": "qlearning:alpha=0.5,epsilon=0.1,gamma=0,h=1"}
    fold.apply(RunEvent(run="r", agent="a", world="w", n_actions=3, n_sensors=2,
                        histories=(1,), seed=7, config=config))  # fmt: skip
    fold.apply(ObsEvent(run="r", agent="a", t=0, s=0))
    taken = []
    for t in range(steps):
        action = fold.act("r", "a")
        taken.append(action.a)
        if action.a == 1:
            fold.apply(RewardEvent(run="r", agent="a", t=t, value=1))
        fold.apply(ObsEvent(run="r", agent="a", t=t + 1, s=0))
    return taken


def test_q_learning_learns_in_the_fold_and_a_refold_decides_alike() -> None:
    live = Fold()
    taken = _play(live, 300)
    assert sum(a == 1 for a in taken[-100:]) > 85  # greedy on the rewarded action
    q = live.state("r", "a").strategy
    assert isinstance(q, QLearning) and max(q.q.values(), key=lambda row: row[1])[1] > 0.5
    events = []
    recorder = Fold()
    original = recorder.apply

    def keep(event: object) -> bool:
        events.append(event)
        return original(event)  # type: ignore[arg-type]

    recorder.apply = keep  # type: ignore[method-assign]
    _play(recorder, 300)
    checker = Fold(verify=True)
    for event in events:
        checker.apply(event)  # type: ignore[arg-type]
    stats = checker.verify_stats()
    assert stats["decisions"] == 300 and stats["share"] == 1.0


def test_the_mixture_over_h_backs_off_to_shorter_histories() -> None:
    from sct_model import SMCModel

    model = SMCModel(2, 3, (1, 2))
    model.reset(0)
    assert model.p_mixture(0, 1) == pytest.approx(1 / 3)  # nothing seen: uniform
    for _ in range(6):
        model.step(0, 0)
    # context (0, 0, a=0) seen often with s' = 0: close to 1, never 1; others never 0
    assert 0.7 < model.p_mixture(0, 0) < 1.0
    assert 0 < model.p_mixture(0, 2) < 0.1
    assert sum(model.p_mixture(0, s) for s in range(3)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="allowed"):
        model.p_mixture(0, 0, prior=0)


def test_a_fold_restored_from_a_snapshot_keeps_what_q_learning_learnt() -> None:
    whole = Fold()
    taken = _play(whole, 300)
    half = Fold()
    first = _play(half, 150)
    restored = half.copy()
    q_half = half.state("r", "a").strategy
    q_restored = restored.state("r", "a").strategy
    assert isinstance(q_half, QLearning) and isinstance(q_restored, QLearning)
    assert q_restored is not q_half and q_restored.q == q_half.q and q_restored.q
    rest = []
    for t in range(150, 300):  # the second half of _play, on the restored fold
        action = restored.act("r", "a")
        rest.append(action.a)
        if action.a == 1:
            restored.apply(RewardEvent(run="r", agent="a", t=t, value=1))
        restored.apply(ObsEvent(run="r", agent="a", t=t + 1, s=0))
    assert first + rest == taken  # the same decisions as a fold that was never restored
    q_whole = whole.state("r", "a").strategy
    assert isinstance(q_whole, QLearning)
    assert q_restored.q == q_whole.q
