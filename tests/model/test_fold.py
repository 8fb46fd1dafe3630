"""The fold: one function applies one event; the vectorized path leaves the same state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sct_model import BeliefConfig, Fold, FoldError
from sct_model.events import ActionEvent, Event, ObjectEvent, ObsEvent, RewardEvent, RunEvent
from tests.model.logs import random_log, step_columns

STEP_KINDS = (ObsEvent, ActionEvent, RewardEvent, ObjectEvent)


def fold_columns(
    log: list[Event], fold: Fold, chunk: int = 10_000, kinds: tuple[type, ...] = STEP_KINDS
) -> Fold:
    buf: list[Event] = []

    def flush() -> None:
        for i in range(0, len(buf), chunk):
            part = buf[i : i + chunk]
            fold.apply_columns(part[0].run, part[0].agent, step_columns(part))
        buf.clear()

    for e in log:
        if isinstance(e, kinds):
            buf.append(e)
        else:
            flush()
            fold.apply(e)
    flush()
    return fold


def same_models(a: Fold, b: Fold) -> None:
    assert a.summary() == b.summary()
    for key, st in a.agents.items():
        m1, m2 = st.model, b.agents[key].model
        for h in m1.histories:
            for obj in (None, *m1.object_labels):
                x, y = m1.smc_table(h, obj), m2.smc_table(h, obj)
                assert all(np.array_equal(x[k], y[k]) for k in x)
        assert st.pending == b.agents[key].pending
        assert st.last_action == b.agents[key].last_action


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("chunk", [7, 10_000])
@pytest.mark.parametrize("objects_in_columns", [False, True])
def test_columns_fold_equals_event_fold(seed: int, chunk: int, objects_in_columns: bool) -> None:
    log = random_log(seed, steps=150, episodes=3)
    a = Fold()
    a.apply_all(log)
    kinds = STEP_KINDS if objects_in_columns else STEP_KINDS[:3]
    b = fold_columns(log, Fold(), chunk, kinds)
    same_models(a, b)
    st = next(iter(a.agents.values()))
    assert st.rewards > 0 and st.penalties > 0 and st.model.total_steps == 447


def test_other_history_lengths_on_replay() -> None:
    log = random_log(1, steps=200, episodes=1)
    f = Fold(histories=(1, 2, 3, 4, 5))
    f.apply_all(log)
    st = next(iter(f.agents.values()))
    assert st.model.histories == (1, 2, 3, 4, 5)
    smcs = [st.model.n_smcs(h) for h in (1, 2, 3, 4, 5)]
    # 199 steps are complete (the last action has no s(t+1)); step t counts where t >= h
    totals = [int(st.model.smc_table(h)["n"].sum()) for h in (1, 2, 3, 4, 5)]
    assert totals == [198, 197, 196, 195, 194]
    assert smcs[0] < smcs[-1] <= totals[-1]


def test_snapshot_then_tail_equals_full_fold() -> None:
    log = random_log(2, steps=200, episodes=2)
    full = Fold()
    full.apply_all(log)
    half = Fold()
    half.apply_all(log[: len(log) // 2])
    resumed = Fold.from_state_dict(*half.state_dict())
    resumed.apply_all(log[len(log) // 2 :])
    same_models(full, resumed)
    copied = half.copy()
    copied.apply_all(log[len(log) // 2 :])
    same_models(full, copied)
    assert half.events < full.events  # the copy shares nothing with the fold it copied


@pytest.mark.parametrize("seed", range(4))
def test_mixture_belief_alike_by_columns_by_events_and_from_a_snapshot(seed: int) -> None:
    """The belief over the history lengths mixed: the fold by columns and the fold event by
    event give the same summary (its ``belief_mix`` included), and so does a fold restored
    from a snapshot half-way; a snapshot is tagged with the mixture."""
    mix = BeliefConfig(mixture=True)
    log = random_log(seed, steps=150, episodes=3)
    a = Fold(belief=mix)
    a.apply_all(log)
    b = fold_columns(log, Fold(belief=mix), 7)
    same_models(a, b)
    belief = a.summary()["agents"][0]["belief_mix"]
    assert belief and abs(sum(belief.values()) - 1.0) < 1e-12
    half = Fold(belief=mix)
    half.apply_all(log[: len(log) // 2])
    resumed = Fold.from_state_dict(*half.state_dict())
    assert resumed.version_tag == half.version_tag
    assert resumed.version_tag.endswith("/belief=window:10:0.01:mix:2.0")
    resumed.apply_all(log[len(log) // 2 :])
    same_models(a, resumed)
    plain = Fold()
    plain.apply_all(log)
    assert "belief_mix" not in plain.summary()["agents"][0]
    assert plain.summary()["agents"][0]["belief"] == a.summary()["agents"][0]["belief"]


def test_out_of_order_events_are_fold_errors() -> None:
    run = RunEvent(run="r", agent="a", world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0)
    f = Fold()
    with pytest.raises(FoldError, match="no run event"):
        f.apply(ObsEvent(run="r", agent="a", t=0, s=0))
    assert f.apply(run) is True
    assert f.apply(run) is False  # the same run event again: a duplicate
    with pytest.raises(FoldError, match="already started"):
        f.apply(replace(run, n_actions=3))
    assert f.apply(ObsEvent(run="r", agent="a", t=0, s=0)) is True
    assert f.apply(ObsEvent(run="r", agent="a", t=0, s=0)) is False  # a retried obs(0)
    with pytest.raises(FoldError, match="does not follow"):
        f.apply(ObsEvent(run="r", agent="a", t=1, s=0))
    with pytest.raises(FoldError, match="out of range"):
        f.apply(ActionEvent(run="r", agent="a", t=0, a=5))
    f.apply(ActionEvent(run="r", agent="a", t=0, a=1))
    assert f.apply(ActionEvent(run="r", agent="a", t=0, a=1)) is False  # the same again
    with pytest.raises(FoldError, match="already decided"):
        f.apply(ActionEvent(run="r", agent="a", t=0, a=0))
    cols = step_columns([ObsEvent(run="r", agent="a", t=3, s=0)])
    with pytest.raises(FoldError, match="does not follow"):
        f.apply_columns("r", "a", cols)


def agent_log(seed: int, steps: int) -> list[Event]:
    """A log written the way the service writes it: each action is the fold's own decision."""
    run = RunEvent(
        run="v", agent="a", world="toy", n_actions=4, n_sensors=5, histories=(1, 2, 3), seed=seed
    )
    f = Fold()
    out: list[Event] = [run]
    f.apply(run)
    st = f.state("v", "a")
    s = 0
    for t in range(steps):
        out.append(ObsEvent(run="v", agent="a", t=t, s=s))
        f.apply(out[-1])
        d = st.decide()
        out.append(ActionEvent(run="v", agent="a", t=t, a=d.action, mode=d.mode))
        f.apply(out[-1])
        if d.action == 2 and s == 3:
            out.append(RewardEvent(run="v", agent="a", t=t, value=1))
            f.apply(out[-1])
        s = (s + d.action + (t % 3 == 0)) % 5
    return out


def test_verify_recomputes_every_decision() -> None:
    log = agent_log(5, 800)
    f = Fold(verify=True)
    f.apply_all(log)
    assert f.verify_stats() == {
        "decisions": 800,
        "matches": 800,
        "share": 1.0,
        "first_mismatch": None,
    }
    tampered = [
        ActionEvent(run=e.run, agent=e.agent, t=e.t, a=(e.a + 1) % 4)
        if isinstance(e, ActionEvent) and e.t % 10 == 0
        else e
        for e in log
    ]
    g = Fold(verify=True)
    g.apply_all(tampered)
    # every tampered action mismatches; the changed state makes some later ones differ too
    stats = g.verify_stats()
    assert 0.5 < stats["share"] <= 0.9
    assert stats["first_mismatch"]["t"] == 0 and stats["first_mismatch"]["episode"] == 1


@pytest.mark.parametrize("seed", range(4))
def test_columns_leave_the_position_apply_leaves(seed: int) -> None:
    """What decides a duplicate next (episode, rewards and objects taken) is the same either
    way, so a service resumed from a columns replay takes the same events as one that was not."""
    log = random_log(seed, steps=60, episodes=3)[:-1]  # no end
    a = Fold()
    a.apply_all(log)
    b = fold_columns(log, Fold(), 25, STEP_KINDS)
    for key, st in a.agents.items():
        other = b.agents[key]
        assert (st.episode, st.t, st.last_action) == (other.episode, other.t, other.last_action)
        assert st.feedback == other.feedback and st.marks == other.marks
