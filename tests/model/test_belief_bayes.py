"""The swap filter (``BeliefConfig(method="bayes")``, issue 25): hand-computed steps, the plain
product at hazard 0, its settings, and the model still a fold (step, batch, snapshot, replay)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sct_model import Belief, BeliefConfig, Fold, SMCModel
from sct_model.belief import bayes_step
from sct_model.events import ActionEvent, ObjectEvent, ObsEvent, RunEvent
from tests.model.test_belief import learn, world


def test_two_objects_by_hand() -> None:
    eps, hazard = 0.01, 0.1
    b = Belief(BeliefConfig("bayes", hazard=hazard, epsilon=eps), 1)
    b.add_object("can")
    b.add_object("box")
    b.reset()
    assert b.values(0) == {"can": 0.5, "box": 0.5}
    b.observe(0, [0.5, 0.1])
    # the prior of the first step is uniform whatever the hazard: 0.5 * 0.51 vs 0.5 * 0.11
    can = 0.51 / (0.51 + 0.11)
    assert b.values(0)["can"] == pytest.approx(can, abs=1e-15)
    b.observe(0, [0.5, 0.1])
    prior_can = 0.9 * can + 0.1 * (1 - can)  # stays, or was swapped in
    prior_box = 0.9 * (1 - can) + 0.1 * can
    want = prior_can * 0.51 / (prior_can * 0.51 + prior_box * 0.11)
    assert b.values(0)["can"] == pytest.approx(want, abs=1e-15)
    assert sum(b.values(0).values()) == pytest.approx(1.0, abs=1e-15)


def test_hazard_zero_is_the_plain_product() -> None:
    rng = np.random.default_rng(3)
    eps = 0.02
    b = Belief(BeliefConfig("bayes", hazard=0.0, epsilon=eps), 1)
    for label in ("a", "b", "c"):
        b.add_object(label)
    b.reset()
    logs = np.zeros(3)
    for _ in range(40):
        p = rng.random(3)
        b.observe(0, p.tolist())
        logs += np.log(eps + p)
    want = np.exp(logs - np.max(logs))
    want /= want.sum()
    got = b.values(0)
    assert [got[o] for o in ("a", "b", "c")] == pytest.approx(want.tolist(), abs=1e-12)


def test_a_hazard_keeps_every_object_within_reach() -> None:
    """After long evidence for one object, the filter turns to the other within a few
    informative steps; the plain product (hazard 0) needs as many steps as it had."""

    def turn(hazard: float) -> int:
        belief = [0.5, 0.5]
        for _ in range(200):
            belief = bayes_step(belief, [0.9, 0.1], hazard)
        for k in range(1, 1000):
            belief = bayes_step(belief, [0.1, 0.9], hazard)
            if belief[1] > 0.5:
                return k
        return 1000

    assert turn(0.1) <= 3
    assert turn(0.0) >= 200


@pytest.mark.parametrize("bad", [-0.1, 1.5, math.nan, math.inf, True, "0.1", None])
def test_bad_hazards_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match=r"belief hazard .*allowed: a probability, 0 <= hazard"):
        BeliefConfig("bayes", hazard=bad)  # type: ignore[arg-type]


def test_the_method_is_checked_and_tagged() -> None:
    with pytest.raises(ValueError, match="allowed: window, leaky, bayes"):
        BeliefConfig("kalman")
    assert BeliefConfig("bayes", hazard=0.25).tag() == "bayes:0.25:0.01"
    assert BeliefConfig("bayes", hazard=1.0).hazard == 1.0  # a probability: 1 is one


def _labelled_then_test() -> tuple[list[int], list[int], list[str | None]]:
    rng = np.random.default_rng(7)
    actions, sensors, labels = [], [], []
    s = 0
    for k in range(600):
        obj = "can" if (k // 50) % 3 != 2 else "box"  # box met late, then both again
        a = int(rng.integers(4))
        s = world(obj, s, a)
        actions.append(a)
        sensors.append(s)
        labels.append(obj if k < 400 else None)
    return actions, sensors, labels


def test_batch_and_step_by_step_give_the_same_belief() -> None:
    actions, sensors, labels = _labelled_then_test()
    config = BeliefConfig("bayes", hazard=0.05, mixture=True)
    one = SMCModel(4, 5, (1, 2, 3), belief=config)
    one.reset(0)
    for a, s, o in zip(actions, sensors, labels, strict=True):
        one.step(a, s, obj=o)
    many = SMCModel(4, 5, (1, 2, 3), belief=config)
    many.reset(0)
    many.extend(actions[:123], sensors[:123], objects=labels[:123])  # box met inside a batch
    many.extend(actions[123:], sensors[123:], objects=labels[123:])
    for h in (1, 2, 3, "mix"):
        want, got = one.belief_values(h), many.belief_values(h)
        assert got == pytest.approx(want, abs=1e-9), h
    again = SMCModel.from_state_dict(one.state_dict())
    a, s = 1, world("box", sensors[-1], 1)
    one.step(a, s)
    again.step(a, s)
    assert again.belief_values(2) == one.belief_values(2)


def test_the_fold_recomputes_it_for_any_h_and_keeps_it_in_a_snapshot() -> None:
    actions, sensors, labels = _labelled_then_test()
    run = RunEvent(run="r", agent="a", world="toy", n_actions=4, n_sensors=5, seed=0,
                   histories=(1, 2, 3), config={})  # fmt: skip
    events: list[object] = [run, ObsEvent(run="r", agent="a", t=0, s=0)]
    for t, (a, s, o) in enumerate(zip(actions, sensors, labels, strict=True)):
        if t == 0 or o != labels[t - 1]:
            events.append(ObjectEvent(run="r", agent="a", t=t, label=o))
        events.append(ActionEvent(run="r", agent="a", t=t, a=a))
        events.append(ObsEvent(run="r", agent="a", t=t + 1, s=s))
    config = BeliefConfig("bayes", hazard=0.2)
    for hs in ((1, 2, 3), (2,)):
        fold = Fold(hs, config)
        for e in events:
            fold.apply(e)  # type: ignore[arg-type]
        model = SMCModel(4, 5, hs, belief=config)
        model.reset(0)
        for a, s, o in zip(actions, sensors, labels, strict=True):
            model.step(a, s, obj=o)
        got = fold.state("r", "a").model
        for h in hs:
            assert got.belief_values(h) == pytest.approx(model.belief_values(h), abs=1e-12)
        copy = fold.copy()
        assert copy.belief == config
        for h in hs:
            assert copy.state("r", "a").model.belief_values(h) == got.belief_values(h)


def test_the_filter_recognises_after_swaps() -> None:
    rng = np.random.default_rng(0)
    m = SMCModel(4, 5, histories=(1, 2), belief=BeliefConfig("bayes", hazard=0.1))
    learn(m, rng)
    s = 0
    m.reset(s)
    right = 0
    for obj in ["can", "box", "can", "box", "box", "can"]:
        for _ in range(10):
            a = int(rng.integers(4))
            s = world(obj, s, a)
            m.step(a, s)
        right += max(m.belief_values(1).items(), key=lambda kv: kv[1])[0] == obj
    assert right == 6
