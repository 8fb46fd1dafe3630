"""SMCModel: eq. (1), eq. (2), the paper's worked example, bad input, feedback, snapshots."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from sct_model import SMCModel

LITTLE_LEFT, HARD_LEFT = 0, 1  # the paper's actions 1 and 2
BACKGROUND, POLE = 0, 4  # the paper's readings 1 and 5


def test_worked_example_of_section_iii_a2() -> None:
    """From s(t) = background, "little left" keeps background, "hard left" sees the pole."""
    m = SMCModel(n_actions=4, n_sensors=5, histories=(1,))
    # episode 1: reach the context, then move a little left: background stays
    m.reset(BACKGROUND)
    m.step(LITTLE_LEFT, BACKGROUND)  # step 0 has no h=1 context yet
    ctx = m.context(1)
    assert ctx is not None
    assert m.count(1, LITTLE_LEFT, BACKGROUND) == 0
    m.step(LITTLE_LEFT, BACKGROUND)  # N(1, 1, 1) rises
    # episode 2: the same context, then a hard left: the pole comes into view
    m.reset(BACKGROUND)
    m.step(LITTLE_LEFT, BACKGROUND)
    assert m.context(1) == ctx
    assert m.count(1, LITTLE_LEFT, BACKGROUND) == 1
    assert m.count(1, HARD_LEFT, POLE) == 0
    m.step(HARD_LEFT, POLE)  # N(1, 2, 5) rises
    m.reset(BACKGROUND)
    m.step(LITTLE_LEFT, BACKGROUND)
    assert m.count(1, LITTLE_LEFT, BACKGROUND) == 1
    assert m.count(1, HARD_LEFT, POLE) == 1
    assert m.p(1, LITTLE_LEFT, BACKGROUND) == 1.0
    assert m.p(1, HARD_LEFT, POLE) == 1.0
    assert m.p(1, HARD_LEFT, BACKGROUND) == 0.0
    assert m.n_smcs(1) == 2


def test_eq1_and_eq2_on_a_hand_computed_sequence() -> None:
    m = SMCModel(n_actions=2, n_sensors=2, histories=(1,))
    m.reset(0)
    m.step(0, 1)  # t=0: no context
    m.step(0, 0)  # t=1: c=(s1=1, s0=0, a0=0), a=0 -> 0
    m.step(0, 1)  # t=2: c=(0, 1, 0) -> 1
    m.step(0, 1, reward=1)  # t=3: c=(1, 0, 0) -> 1, rewarded
    m.step(1, 0)  # t=4: c=(1, 1, 0), a=1 -> 0
    m.step(0, 1)  # t=5: c=(0, 1, 1) -> 1
    m.step(0, 0, reward=-1)  # t=6: c=(1, 0, 0) -> 0, penalized
    m.step(0, 1)  # t=7: c=(0, 1, 0) -> 1
    # now s(8)=1, s(7)=0, a(7)=0: context (1, 0, 0), met at t=1, 3, 6
    assert m.count(1, 0) == 3
    assert m.p(1, 0, 0) == pytest.approx(2 / 3)
    assert m.p(1, 0, 1) == pytest.approx(1 / 3)
    assert m.p_reward(1, 0) == pytest.approx(1 / 3)
    assert m.p_penalty(1, 0) == pytest.approx(1 / 3)
    assert m.count(1, 1) == 0
    assert m.untried() == {1}
    assert m.n_smcs(1) == 5  # (100,0,0) (100,0,1) (010,0,1) (110,1,0) (011,0,1)
    assert m.possible_smcs(1) == 2**3 * 2**2


def test_contexts_exist_once_the_episode_has_h_actions() -> None:
    m = SMCModel(3, 3, histories=(1, 2, 3))
    m.reset(0)
    assert [m.context(h) for h in (1, 2, 3)] == [None, None, None]
    assert m.stats().histories == ()
    m.step(0, 1)
    assert m.context(1) is not None and m.context(2) is None
    m.step(1, 2)
    m.step(2, 0)
    assert all(m.context(h) is not None for h in (1, 2, 3))
    m.step(0, 0)  # step 3: counted for h = 1, 2, 3
    assert [m.n_smcs(h) for h in (1, 2, 3)] == [3, 2, 1]


def brute_force(sensors: list[int], actions: list[int], h: int) -> Counter[tuple[object, ...]]:
    out: Counter[tuple[object, ...]] = Counter()
    for t in range(h, len(actions)):
        ctx = (
            tuple(sensors[t - i] for i in range(h + 1)),
            tuple(actions[t - j] for j in range(1, h + 1)),
        )
        out[(ctx, actions[t], sensors[t + 1])] += 1
    return out


def test_counts_equal_a_brute_force_count() -> None:
    rng = np.random.default_rng(3)
    m = SMCModel(3, 4, histories=(1, 2, 4))
    sensors = [int(rng.integers(4))]
    actions: list[int] = []
    m.reset(sensors[0])
    for _ in range(500):
        a, s = int(rng.integers(3)), int(rng.integers(4))
        m.step(a, s)
        actions.append(a)
        sensors.append(s)
    for h in (1, 2, 4):
        table = m.smc_table(h)
        got = Counter()
        for c, a, s, n in zip(
            table["context"], table["a"], table["s_next"], table["n"], strict=True
        ):
            ss, aa = m.decode_context(h, int(c))
            got[((ss, aa), int(a), int(s))] = int(n)
        assert got == brute_force(sensors, actions, h)


def test_bad_input_is_a_clear_error_and_leaves_the_model_unchanged() -> None:
    m = SMCModel(4, 5)
    m.reset(0)
    for a, s in [(0, 1), (1, 2), (2, 3), (3, 4)]:
        m.step(a, s)
    before = (m.episode(), m.smc_table(1)["n"].tolist(), m.total_steps)
    with pytest.raises(ValueError, match=r"action 4 out of range; allowed: 0\.\.3"):
        m.step(4, 0)
    with pytest.raises(ValueError, match=r"sensor value -1 out of range; allowed: 0\.\.4"):
        m.step(0, -1)
    with pytest.raises(ValueError, match="reward 2"):
        m.step(0, 0, reward=2)
    with pytest.raises(ValueError, match="not an integer"):
        m.step(1.5, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="object label"):
        m.step(0, 0, obj="")
    with pytest.raises(ValueError, match="feedback value 0"):
        m.feedback(1, 0)
    with pytest.raises(ValueError, match=r"step 9 out of range; allowed: 0\.\.3"):
        m.feedback(9, 1)
    with pytest.raises(ValueError, match="sensor value 7"):
        m.extend([0, 1], [1, 7])
    after = (m.episode(), m.smc_table(1)["n"].tolist(), m.total_steps)
    assert after == before
    with pytest.raises(ValueError, match="history length 0"):
        SMCModel(4, 5, histories=(0, 1))
    with pytest.raises(ValueError, match="not modelled"):
        m.p(5, 0, 0)
    # h = 20 with the pusher's 8 actions and 5 readings is keyed (by hashed context ids);
    # a world so large that even those do not fit is told the longest history that does
    assert SMCModel(8, 5, histories=(20,)).keys.hashed == (True,)
    with pytest.raises(ValueError, match=r"context ids each.*the longest that fits is 1"):
        SMCModel(4096, 4096, histories=(1, 2))
    with pytest.raises(RuntimeError, match="reset"):
        SMCModel(2, 2).step(0, 0)


def test_late_feedback_equals_feedback_at_the_step() -> None:
    rng = np.random.default_rng(7)
    steps = [(int(rng.integers(4)), int(rng.integers(5))) for _ in range(200)]
    rewards = {
        int(t): int(v)
        for t, v in zip(rng.choice(200, 40, replace=False), rng.choice([-1, 1], 40), strict=True)
    }
    now = SMCModel(4, 5)
    late = SMCModel(4, 5)
    for m in (now, late):
        m.reset(0)
    for t, (a, s) in enumerate(steps):
        now.step(a, s, reward=rewards.get(t, 0), obj="can")
        late.step(a, s, obj="can")
    for t, v in rewards.items():
        late.feedback(t, v)
    for h in (1, 2, 3):
        for obj in (None, "can"):
            x, y = now.smc_table(h, obj), late.smc_table(h, obj)
            assert all((x[k] == y[k]).all() for k in x)
    t, v = next(iter(rewards.items()))
    with pytest.raises(ValueError, match="already has a"):
        late.feedback(t, v)


def test_counts_persist_across_reset_and_per_object_sets_are_separate() -> None:
    m = SMCModel(2, 3, histories=(1,))
    m.reset(0)
    m.step(0, 1, obj="can")
    m.step(1, 2, obj="can")
    m.reset(0)
    m.step(0, 1, obj="box")
    m.step(1, 2, obj="box")
    assert m.n_smcs(1) == 1
    assert m.n_smcs(1, "can") == 1 and m.n_smcs(1, "box") == 1
    assert m.smc_table(1)["n"].tolist() == [2]
    assert m.n_smcs(1, "ball") == 0
    assert m.episodes == 2


def test_state_dict_round_trip() -> None:
    rng = np.random.default_rng(1)
    m = SMCModel(4, 5)
    m.reset(0)
    for _ in range(300):
        m.step(int(rng.integers(4)), int(rng.integers(5)), int(rng.integers(-1, 2)), obj="can")
    copy = SMCModel.from_state_dict(m.state_dict())
    for h in (1, 2, 3):
        x, y = m.smc_table(h), copy.smc_table(h)
        assert all((x[k] == y[k]).all() for k in x)
    assert copy.belief_values(2) == m.belief_values(2)
    assert copy.context(3) == m.context(3)
    d1 = m.select(np.random.default_rng(5))
    d2 = copy.select(np.random.default_rng(5))
    assert d1 == d2


def test_memory_per_count_stays_small() -> None:
    rng = np.random.default_rng(0)
    m = SMCModel(8, 5, histories=(1, 2, 3), belief=None)
    m.reset(0)
    m.extend(rng.integers(8, size=200_000), rng.integers(5, size=200_000))
    counts = sum(m.n_smcs(h) for h in (1, 2, 3))
    contexts = sum(m.n_contexts(h) for h in (1, 2, 3))
    assert counts > 100_000
    folded = m.nbytes()
    assert folded / counts < 40  # a key and three counts of 8 bytes each
    m.select(rng)  # builds the per-context rows of action selection
    assert m.nbytes() > folded
    assert (m.nbytes() - folded) / contexts < 250  # a dict entry and a list of 8 counts


def test_pair_counts_of_a_few_pairs_equal_the_pair_arrays() -> None:
    """N(a, c) of a few pairs, summed in the sorted levels as they stand, equals N(a, c) from
    the pair arrays of the merged table."""
    from sct_model.counts import FEW_PAIRS, SMCCounts, pair_histogram

    rng = np.random.default_rng(5)
    n_actions, n_sensors = 3, 7
    table = SMCCounts(n_actions, n_sensors)
    for size in (40_000, 3_000, 500):  # main, then batches small enough for the recent level
        table.merge_sequence(rng.integers(0, 60_000, size=size, dtype=np.int64))
    assert len(table.smc._rk)  # the levels are not merged: the few-pairs path reads both
    pairs = rng.integers(0, 60_000 // n_sensors + 2, size=FEW_PAIRS, dtype=np.int64)
    few = table.pair_n_many(pairs)
    pk, pv = pair_histogram(*table.smc.arrays(), n_sensors)
    expected = [int(pv[pk == p, 0].sum()) for p in pairs.tolist()]
    assert few.tolist() == expected
    more = np.concatenate((pairs, pairs[:1]))  # past FEW_PAIRS: from the pair arrays
    assert table.pair_n_many(more).tolist() == [*expected, expected[0]]
    assert any(expected) and not all(expected)


def test_distinct_counts_of_unmerged_levels() -> None:
    """SMCs and contexts counted over the main and the recent arrays (a key in both counted
    once) equal those of the merged table."""
    from sct_model.counts import SMCCounts

    rng = np.random.default_rng(8)
    table = SMCCounts(4, 6)
    table.merge_sequence(rng.integers(0, 50_000, size=30_000, dtype=np.int64))
    table.merge_sequence(rng.integers(0, 50_000, size=2_000, dtype=np.int64))
    assert len(table.smc._rk) and not table.smc._delta
    ranges = [(0, 50_000), (1_234, 20_011), (7, 8), (60_000, 70_000)]
    found = [
        (table.smc.count_range(lo, hi), table.n_contexts(lo // 6, hi // 6)) for lo, hi in ranges
    ]
    keys, _ = table.smc.arrays()  # merged now
    assert not len(table.smc._rk)
    for (lo, hi), (smcs, contexts) in zip(ranges, found, strict=True):
        inside = keys[(keys >= lo) & (keys < hi)]
        assert smcs == len(inside)
        assert contexts == len(np.unique(keys[(keys >= lo // 6 * 6) & (keys < hi // 6 * 6)] // 24))


@pytest.mark.parametrize("share", [0.1, 0.5, 1.0])
def test_fold_keys_with_flags_in_the_low_bits_equals_counting_them_apart(share: float) -> None:
    """The one-sort histogram (flags carried in two low bits) equals counting the rewarded and
    the penalized keys apart, with both flags on one step too."""
    from sct_model import counts

    def apart(keys: np.ndarray, r: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uk, n = counts._unique_counts(keys)
        vals = np.zeros((len(uk), 3), dtype=np.int64)
        vals[:, 0] = n
        for col, extra in ((1, r), (2, p)):
            rk, rn = counts._unique_counts(keys[extra > 0])
            vals[uk.searchsorted(rk), col] = rn
        return uk, vals

    rng = np.random.default_rng(int(share * 10))
    for n in (1, 7, 5_000):
        keys = rng.integers(0, 3 * n + 1, size=n, dtype=np.int64)
        r = (rng.random(n) < share).astype(np.int64)
        for p in ((1 - r) * (rng.random(n) < share), (rng.random(n) < share).astype(np.int64)):
            got, expected = counts.fold_keys(keys, r, p), apart(keys, r, p)
            assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])


def test_rows_inserted_equals_numpy_insert() -> None:
    from sct_model.counts import _rows_inserted

    rng = np.random.default_rng(3)
    for n, m in ((0, 3), (5, 0), (10, 4), (1000, 300)):
        vals = rng.integers(0, 9, size=(n, 3), dtype=np.int64)
        at = np.sort(rng.integers(0, n + 1, size=m))
        rows = rng.integers(0, 9, size=(m, 3), dtype=np.int64)
        assert np.array_equal(_rows_inserted(vals, at, rows), np.insert(vals, at, rows, axis=0))
