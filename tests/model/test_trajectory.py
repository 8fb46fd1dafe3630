"""``SMCModel.fold_traced``: the belief and the distinct SMCs after every point of a batch are,
float for float, what the step-by-step fold gives after the same steps, and the model is the
one ``fold_episodes`` leaves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sct_model import BeliefConfig, SMCModel
from sct_model.events import Event, Kind, ObsEvent
from sct_model.fold import Fold, StepColumns
from sct_model.model import LabelCodes, Steps
from sct_model.trajectory import window_sums
from tests.synthetic import walk_events

LABELS = ("can", "box", "small can")


def segments_of(rng: np.random.Generator, n_a: int, n_s: int, shape: list[int]) -> list[Steps]:
    """Segments of the given lengths (a negative length: a new episode), with swaps of
    objects inside them, steps without an object, and some objects met late."""
    out = []
    for k, length in enumerate(shape):
        n = abs(length)
        s0 = None if (length >= 0 and k == 0) else int(rng.integers(n_s))
        actions = rng.integers(n_a, size=n)
        # observations that depend on the action and the object, so that p is rarely 0
        obj = np.repeat(rng.integers(-1, len(LABELS), size=max(1, n // 7 + 1)), 7)[:n]
        noise = rng.random(n) < 0.2
        sensors = np.where(noise, rng.integers(n_s, size=n), (actions + obj + 1) % n_s)
        rewards = (rng.random(n) < 0.1).astype(np.int64)
        if k % 2:
            labels: list[str | None] | LabelCodes = LabelCodes(obj.astype(np.int64), LABELS)
        else:
            labels = [None if c < 0 else LABELS[c] for c in obj.tolist()]
        out.append(Steps(s0, actions, sensors, rewards, None, labels))
    return out


def step_by_step(model: SMCModel, segments: list[Steps]) -> list[tuple[dict, dict]]:
    """The belief and SMC counts after each point, folding one step at a time."""
    points = []

    def point() -> None:
        belief = {h: model.belief_values(h) for h in model.histories}
        points.append((belief, {h: model.n_smcs(h) for h in model.histories}))

    for seg in segments:
        if seg.s0 is not None:
            model.reset(seg.s0)
            point()
        if isinstance(seg.objects, LabelCodes):
            labels = [None if c < 0 else seg.objects.labels[c] for c in seg.objects.codes]
        else:
            labels = list(seg.objects or [None] * len(seg.actions))
        rewards = seg.rewards if seg.rewards is not None else [0] * len(seg.actions)
        for a, s, r, o in zip(seg.actions, seg.observations, rewards, labels, strict=True):
            model.step(int(a), int(s), int(r), o)
            point()
    return points


def assert_same(traced: SMCModel, segments: list[Steps], reference: SMCModel) -> None:
    want = step_by_step(reference, segments)
    got = traced.fold_traced(segments)
    assert len(got.known) == len(want)
    for p, (belief, smcs) in enumerate(want):
        k = int(got.known[p])
        for i, h in enumerate(traced.histories):
            values = dict(zip(got.objects[:k], got.belief[i][p, :k].tolist(), strict=True))
            assert values == belief[h], (p, h)  # equal floats, not close ones
            assert int(got.smcs[p, i]) == smcs[h], (p, h)
    assert traced.state_dict()["belief"] == reference.state_dict()["belief"]
    for h in traced.histories:
        assert traced.n_smcs(h) == reference.n_smcs(h)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**31),
    st.integers(1, 4),
    st.integers(2, 5),
    st.sets(st.integers(1, 6), min_size=1, max_size=3),
    st.sampled_from([1, 3, 10, 20]),
    st.sampled_from([0.01, 1e-9, 0.5, 1.0]),
    st.lists(st.integers(-40, 40), min_size=1, max_size=5),
)
def test_the_trajectory_is_the_step_by_step_one(
    seed: int,
    n_a: int,
    n_s: int,
    hs: set[int],
    window: int,
    epsilon: float,
    shape: list[int],
) -> None:
    rng = np.random.default_rng(seed)
    belief = BeliefConfig(window=window, epsilon=epsilon)
    traced = SMCModel(n_a, n_s, tuple(hs), belief=belief)
    reference = SMCModel(n_a, n_s, tuple(hs), belief=belief)
    for m in (traced, reference):
        m.reset(0)
    # a first stretch step by step on both, then batches that continue it or start anew
    warm = segments_of(rng, n_a, n_s, [int(rng.integers(0, 30))])
    step_by_step(traced, warm)
    step_by_step(reference, warm)
    for _ in range(2):
        assert_same(traced, segments_of(rng, n_a, n_s, shape), reference)


@pytest.mark.parametrize("histories", [(1,), (1, 2, 3), (2, 5)])
def test_a_long_log_with_swaps_and_episodes(histories: tuple[int, ...]) -> None:
    rng = np.random.default_rng(len(histories))
    traced = SMCModel(3, 4, histories)
    reference = SMCModel(3, 4, histories)
    for m in (traced, reference):
        m.reset(1)
    assert_same(traced, segments_of(rng, 3, 4, [300, -500, -50, -1, -800]), reference)
    assert_same(traced, segments_of(rng, 3, 4, [200]), reference)


def test_window_sums_are_fsum() -> None:
    """Each window's sum is math.fsum's, also for values the integer split cannot hold."""
    import math

    rng = np.random.default_rng(5)
    values = np.log(0.01 + rng.random((400, 3)))
    values[7, 1] = 1e-17  # too near 0 to split: that column is summed by fsum
    values[9, 2] = 0.0
    starts = np.repeat(np.arange(0, 400, 37), 37)[:400]
    for window in (1, 10, 16, 17):
        sums = window_sums(values, starts, window)
        for j in range(400):
            b = max(j - window + 1, int(starts[j]))
            for c in range(3):
                assert sums[j, c] == math.fsum(values[b : j + 1, c].tolist())


def _columns(events: list[Event], labels: tuple[str, ...]) -> StepColumns:
    """Step columns of obs, action, reward and object events."""
    value = {"obs": "s", "action": "a", "reward": "value"}

    def code(e: Event) -> int:
        label = e.object if isinstance(e, ObsEvent) else getattr(e, "label", None)
        return -1 if label is None else labels.index(label)

    return StepColumns(
        kind=np.array([Kind.named(e.kind) for e in events], dtype=np.int8),
        t=np.array([e.t for e in events], dtype=np.int64),
        value=np.array([getattr(e, value.get(e.kind, "t")) for e in events], dtype=np.int64),
        obj=np.array([code(e) for e in events], dtype=np.int32),
        labels=labels,
    )


def test_fold_columns_traced_is_apply_event_by_event() -> None:
    """Per observation of a stretch, the belief and SMC counts ``apply`` leaves after it; a
    stretch whose obs(0) may repeat its episode's opening is left to ``apply``."""
    events = list(walk_events(400, episode=90, label_obs=True, seed=3, end=False))
    head, body = events[:2], events[2:]  # the run and phase events, then steps and objects
    by_events, by_columns = Fold(), Fold()
    for e in head:
        by_events.apply(e)
        by_columns.apply(e)
    want = []
    for e in body:
        by_events.apply(e)
        if isinstance(e, ObsEvent):
            m = by_events.state("run1", "agent1").model
            want.append(
                ([m.belief_values(h) for h in m.histories], [m.n_smcs(h) for h in m.histories])
            )
    got = by_columns.apply_columns_traced("run1", "agent1", _columns(body, ("ball", "cup")))
    assert got is not None and len(got.known) == len(want)
    for p, (belief, smcs) in enumerate(want):
        k = int(got.known[p])
        for i, values in enumerate(belief):
            assert dict(zip(got.objects[:k], got.belief[i][p, :k].tolist(), strict=True)) == values
        assert got.smcs[p].tolist() == smcs
    # an obs(0) again at once: apply may take it as a retry; the columns leave it to apply
    again = [ObsEvent(run="run1", agent="agent1", t=0, s=1)] * 2
    assert by_columns.apply_columns_traced("run1", "agent1", _columns(again, ())) is None
