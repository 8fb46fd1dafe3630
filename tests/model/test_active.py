"""Active perception (issue 25): the strategy picks the action whose reading tells the objects
apart, leaves the choice to the schema where it has nothing to gain, keeps the model's own swap
filter, and a fold recomputes its decisions (also from a snapshot)."""

from __future__ import annotations

import numpy as np
import pytest

from sct_model import BeliefConfig, Fold, SMCModel, strategy
from sct_model.active import ActivePerception, expected_entropy, information_gain
from sct_model.events import ObjectEvent, ObsEvent, PhaseEvent, RunEvent
from sct_model.selection import DecisionSchema

# Two objects, three actions, four readings. Action 0 reads 0 for both (tells nothing),
# action 1 reads 1 for "x" and 2 for "y" (tells them apart), action 2 reads 3 for both.
TABLE = {"x": (0, 1, 3), "y": (0, 2, 3)}


def reading(obj: str, a: int, rng: np.random.Generator) -> int:
    if rng.random() < 0.1:  # a little noise, so every reading is possible
        return int(rng.integers(4))
    return TABLE[obj][a]


def learnt(belief: BeliefConfig | None = None) -> SMCModel:
    rng = np.random.default_rng(0)
    m = SMCModel(3, 4, histories=(1,), belief=belief or BeliefConfig("bayes", hazard=0.1))
    for obj in ("x", "y", "x", "y"):
        m.reset(0)
        for _ in range(800):
            a = int(rng.integers(3))
            m.step(a, reading(obj, a, rng), obj=obj)
    return m


def test_the_informative_action_has_the_largest_gain_and_is_chosen() -> None:
    m = learnt()
    m.reset(0)
    m.step(0, 0)  # one step in: a context exists, the belief is still even
    active = ActivePerception(hazard=0.1)
    active.learn(m, 0, m.episodes)
    got = m.object_predictions(1)
    assert got is not None
    pred, seen = got
    assert seen.all()
    b = active.values(m.object_labels)
    gain = information_gain(b, pred, 0.1, 0.01)
    assert np.all(gain >= -1e-12)
    assert gain[1] > 0.5 > max(gain[0], gain[2])
    rng = np.random.default_rng(1)
    decisions = {active.choose(m.stats(), rng) for _ in range(20)}
    assert {d.action for d in decisions} == {1}
    assert {d.mode for d in decisions} == {"explore"}


def test_active_gains_at_least_as_much_as_random_on_every_decision() -> None:
    """Along a test episode with swaps: at every decision the strategy makes itself, the
    expected entropy reduction of its action is the largest, so at least the mean over the
    actions (what a random choice gains on average)."""
    m = learnt()
    rng = np.random.default_rng(5)
    m.reset(0)
    active = ActivePerception(hazard=0.1, sure=0.999)
    made = 0
    for t in range(120):
        obj = "x" if (t // 10) % 2 == 0 else "y"
        active.learn(m, 0, m.episodes)
        d = active.choose(m.stats(), rng)
        seen = active._seen
        if active._scores is not None and active._pred is not None and seen is not None:
            gain = information_gain(active.values(m.object_labels), active._pred, 0.1, 0.01)
            # among the actions every object has tried here (the others' readings would
            # only count against an object that never tried them); none: the schema's
            tried = gain[np.all(seen, axis=0)]
            if not len(tried):
                m.step(d.action, reading(obj, d.action, rng))
                continue
            made += 1
            assert gain[d.action] >= float(np.mean(tried)) - 1e-12
            assert gain[d.action] == pytest.approx(float(np.max(tried)))
        m.step(d.action, reading(obj, d.action, rng))
    assert made > 20


def test_its_belief_is_the_models_swap_filter() -> None:
    m = learnt(BeliefConfig("bayes", hazard=0.2, epsilon=0.01))
    rng = np.random.default_rng(2)
    m.reset(0)
    active = ActivePerception(hazard=0.2, epsilon=0.01)
    before: dict[str, float] | None = None
    for t in range(60):
        active.learn(m, 0, m.episodes)  # takes in the step before this decision
        if before is not None:
            mine = active.belief.values(0)
            assert mine == pytest.approx(before, abs=1e-12)
        d = active.choose(m.stats(), rng)
        m.step(d.action, reading("x" if t < 30 else "y", d.action, rng))
        before = m.belief_values(1)


def test_it_leaves_the_choice_to_the_schema_when_sure_or_alone() -> None:
    m = learnt()
    m.reset(0)
    rng = np.random.default_rng(3)
    active = ActivePerception(hazard=0.01, sure=0.9)
    for _ in range(15):  # long evidence for "x": the belief is sure
        active.learn(m, 0, m.episodes)  # (it takes in each step at the next decision)
        m.step(1, 1)
    active.learn(m, 0, m.episodes)
    assert max(active.values(m.object_labels)) >= 0.9
    schema = DecisionSchema()
    for seed in range(5):
        mine = active.choose(m.stats(), np.random.default_rng(seed))
        assert mine == schema.choose(m.stats(), np.random.default_rng(seed))
    alone = SMCModel(3, 4, histories=(1,), belief=None)
    alone.reset(0)
    for _ in range(50):
        a = int(rng.integers(3))
        alone.step(a, reading("x", a, rng), obj="x")
    active = ActivePerception()
    active.learn(alone, 0, alone.episodes)
    assert active._scores is None  # one object: nothing to tell apart


def test_depth_two_looks_ahead_and_still_finds_the_informative_action() -> None:
    m = learnt()
    m.reset(0)
    m.step(0, 0)
    one, two = ActivePerception(depth=1), ActivePerception(depth=2)
    one.learn(m, 0, m.episodes)
    two.learn(m, 0, m.episodes)
    assert one._scores is not None and two._scores is not None
    assert int(np.argmin(two._scores)) == 1
    # the entropy after the first reading, plus that expected after the second (>= 0)
    assert np.all(two._scores >= one._scores - 1e-12)
    assert int(np.argmin(one._scores)) == 1


def test_expected_entropy_of_identical_objects_is_the_prior_entropy() -> None:
    pred = np.full((2, 3, 4), 0.25)
    e, q, post = expected_entropy(np.array([0.5, 0.5]), pred, 0.1, 0.01)
    assert e == pytest.approx([1.0, 1.0, 1.0])
    assert q.sum(axis=1) == pytest.approx([1.0, 1.0, 1.0])
    assert post[..., 0] == pytest.approx(0.5)


def test_its_name_rebuilds_it_and_bad_settings_are_refused() -> None:
    active = ActivePerception(depth=2, hazard=1 / 30, h=2, sure=0.9)
    again = strategy(active.name)
    assert isinstance(again, ActivePerception)
    assert (again.depth, again.hazard, again.h, again.sure) == (2, 1 / 30, 2, 0.9)
    assert strategy("active").name.startswith("active:depth=1,")
    for bad, what in (("depth=3", "depth"), ("hazard=2", "hazard"), ("h=0", "h"),
                      ("sure=0", "sure"), ("epsilon=0", "epsilon")):  # fmt: skip
        with pytest.raises(ValueError, match=what):
            strategy(f"active:{bad}")


def _events(name: str) -> tuple[Fold, list[int]]:
    """A live fold: labelled learning with random actions, then a test under ``name`` (the
    strategy set by a phase event), swapping the objects; the test's actions."""
    rng = np.random.default_rng(11)
    fold = Fold(belief=BeliefConfig("bayes", hazard=0.1))
    run = RunEvent(run="r", agent="a", world="toy", n_actions=3, n_sensors=4, seed=4,
                   histories=(1, 2), config={"strategy": "random"})  # fmt: skip
    fold.apply(run)
    actions: list[int] = []
    obj = "x"
    fold.apply(ObjectEvent(run="r", agent="a", t=0, label=obj))
    fold.apply(ObsEvent(run="r", agent="a", t=0, s=0))
    for t, step in enumerate(range(1400)):
        if step == 1000:
            fold.apply(PhaseEvent(run="r", agent="a", t=t, phase="test", strategy=name))
            fold.apply(ObjectEvent(run="r", agent="a", t=t, label=None))
        if step % 50 == 0 and step < 1000:
            obj = "y" if obj == "x" else "x"
            fold.apply(ObjectEvent(run="r", agent="a", t=t, label=obj))
        if step >= 1000 and step % 10 == 0:
            obj = "y" if obj == "x" else "x"
        action = fold.act("r", "a")
        if step >= 1000:
            actions.append(action.a)
        fold.apply(ObsEvent(run="r", agent="a", t=t + 1, s=reading(obj, action.a, rng)))
    return fold, actions


def test_a_verifying_fold_without_a_belief_recomputes_every_decision() -> None:
    name = ActivePerception(depth=2, hazard=0.1).name
    _, actions = _events(name)
    assert len(set(actions)) > 1
    again = Fold(belief=None, verify=True)
    # the live fold's events, replayed: the runs's and every obs/action/phase/object
    events = _replayable(name)
    for e in events:
        again.apply(e)
    stats = again.verify_stats()
    assert stats["share"] == 1.0 and stats["decisions"] == 1400


def _replayable(name: str) -> list[object]:
    """The events of :func:`_events`, recorded as they were applied."""
    recorded: list[object] = []
    original = Fold.apply

    def spy(self: Fold, event: object) -> bool:
        recorded.append(event)
        return original(self, event)  # type: ignore[arg-type]

    Fold.apply = spy  # type: ignore[method-assign]
    try:
        _events(name)
    finally:
        Fold.apply = original  # type: ignore[method-assign]
    return recorded


def test_a_snapshot_carries_its_belief_and_decides_alike() -> None:
    name = ActivePerception(hazard=0.1).name
    live, _ = _events(name)
    copy = live.copy()
    st, cp = live.state("r", "a"), copy.state("r", "a")
    assert isinstance(cp.strategy, ActivePerception)
    assert cp.strategy.state() == st.strategy.state()  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    for _ in range(30):
        a, b = live.act("r", "a"), copy.act("r", "a")
        assert a.a == b.a
        s = int(rng.integers(4))
        for fold in (live, copy):
            fold.apply(ObsEvent(run="r", agent="a", t=a.t + 1, s=s))
