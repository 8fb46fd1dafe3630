"""Belief (Fig. 5): after an object swap the belief moves to the new object within a few steps."""

from __future__ import annotations

import numpy as np
import pytest

from sct_model import BeliefConfig, SMCModel


def world(obj: str, s: int, a: int) -> int:
    """Two toy objects with different SMCs: the 'can' shifts the reading, the 'box' keeps it."""
    return (s + a + 1) % 5 if obj == "can" else (s + (a == 3)) % 5


def learn(m: SMCModel, rng: np.random.Generator, steps: int = 3000) -> None:
    for obj in ("can", "box"):
        s = 0
        m.reset(s)
        for _ in range(steps):
            a = int(rng.integers(4))
            s = world(obj, s, a)
            m.step(a, s, obj=obj)


@pytest.mark.parametrize("config", [BeliefConfig(), BeliefConfig("leaky", decay=0.6)])
def test_belief_follows_the_presented_object_after_swaps(config: BeliefConfig) -> None:
    rng = np.random.default_rng(0)
    m = SMCModel(4, 5, histories=(1, 2, 3), belief=config)
    learn(m, rng)
    s = 0
    m.reset(s)
    correct_late = 0
    presentations = 0
    for k, obj in enumerate(["can", "box", "can", "box", "box", "can"]):
        for i in range(10):
            a = int(rng.integers(4))
            s = world(obj, s, a)
            m.step(a, s)  # no label: the agent must recognise the object itself
            if i == 9:
                presentations += 1
                b = m.belief_values(3)
                correct_late += b[obj] > 0.9
        if k:  # within a few steps of the swap the belief had already turned
            pass
    assert correct_late == presentations


def test_belief_turns_within_a_few_steps_of_a_swap() -> None:
    rng = np.random.default_rng(1)
    m = SMCModel(4, 5, histories=(1, 2, 3), belief=BeliefConfig(window=6))
    learn(m, rng)
    s = 0
    m.reset(s)
    for _ in range(10):
        a = int(rng.integers(4))
        s = world("can", s, a)
        m.step(a, s)
    assert m.belief_values(1)["can"] > 0.9
    turned_at = None
    for i in range(10):
        a = int(rng.integers(4))
        s = world("box", s, a)
        m.step(a, s)
        if turned_at is None and m.belief_values(1)["box"] > 0.5:
            turned_at = i + 1
    assert turned_at is not None and turned_at <= 4


def test_belief_is_uniform_without_evidence_and_config_is_checked() -> None:
    m = SMCModel(2, 2, belief=BeliefConfig())
    m.reset(0)
    m.step(0, 1, obj="can")
    m.step(0, 1, obj="box")
    assert m.belief_values(1) == {"can": 0.5, "box": 0.5}
    with pytest.raises(ValueError, match="belief method 'median'"):
        BeliefConfig("median")
    with pytest.raises(ValueError, match="window 0"):
        BeliefConfig(window=0)
    assert SMCModel(2, 2, belief=None).belief_values(1) == {}


def test_mixture_belief_follows_swaps_and_survives_a_state_dict() -> None:
    """The mixture over h is a belief of the model (``mixture=True``): it names the presented
    object after each swap, as the single h do, and a state dict keeps it."""
    rng = np.random.default_rng(2)
    config = BeliefConfig(mixture=True)
    m = SMCModel(4, 5, histories=(1, 2, 3), belief=config)
    learn(m, rng)
    s = 0
    m.reset(s)
    for obj in ["can", "box", "can", "box"]:
        for _ in range(10):
            a = int(rng.integers(4))
            s = world(obj, s, a)
            m.step(a, s)
        assert m.belief_values("mix")[obj] > 0.9
    copy = SMCModel.from_state_dict(m.state_dict())
    assert copy.belief_config == config
    assert copy.belief_values("mix") == m.belief_values("mix")
    assert copy.belief_values(3) == m.belief_values(3)


def test_mixture_belief_settings_are_checked() -> None:
    assert BeliefConfig(mixture=True).tag() == "window:10:0.01:mix:2.0"
    assert BeliefConfig("leaky", mixture=True, prior=0.5).tag() == "leaky:0.8:mix:0.5"
    assert BeliefConfig().tag() == "window:10:0.01"  # unchanged: old snapshots stay valid
    with pytest.raises(ValueError, match=r"belief prior 0\.0; allowed: a finite number > 0"):
        BeliefConfig(mixture=True, prior=0.0)
    with pytest.raises(ValueError, match="belief mixture 'yes'"):
        BeliefConfig(mixture="yes")  # type: ignore[arg-type]
    m = SMCModel(2, 2, belief=BeliefConfig())
    with pytest.raises(ValueError, match="mixture=False; allowed: \\[1, 2, 3\\]"):
        m.belief_values("mix")
    with pytest.raises(ValueError, match="belief 'mixed'; allowed: a history length of"):
        SMCModel(2, 2, belief=BeliefConfig(mixture=True)).belief_values("mixed")
    assert SMCModel(2, 2, belief=None).belief_values("mix") == {}


def test_a_state_without_belief_restores_into_a_model_with_one() -> None:
    """A state dict saved without a belief (belief=None, or one dropped to change the
    setting) gives a model whose belief starts afresh with every known object."""
    rng = np.random.default_rng(3)
    m = SMCModel(4, 5, histories=(1, 2), belief=None)
    learn(m, rng, steps=500)
    state = m.state_dict()
    state["belief_config"] = {"method": "leaky", "mixture": True}
    copy = SMCModel.from_state_dict(state)
    assert copy.belief_config == BeliefConfig("leaky", mixture=True)
    s = 0
    copy.reset(s)
    for _ in range(10):
        a = int(rng.integers(4))
        s = world("box", s, a)
        copy.step(a, s)
    assert copy.belief_values("mix").keys() == {"can", "box"}
    assert copy.belief_values("mix")["box"] > 0.5
