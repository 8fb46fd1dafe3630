"""The levels of the sparse counts: merges done a slice at a time read like merges done at
once, at every step in between; and the rows of pair counts stay equal to the SMC counts."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from sct_model import SMCModel
from sct_model import counts as counts_module
from sct_model.counts import SparseCounts
from sct_model.rows import LOW, SHIFT, SPLIT, Rows
from sct_model.slicedmerge import SlicedMerge


@pytest.fixture
def small_levels(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bounds small enough that a few thousand keys pass through every level and merge."""
    monkeypatch.setattr(counts_module, "DELTA_KEYS", 8)
    monkeypatch.setattr(counts_module, "MIN_RECENT", 16)


def test_every_lookup_between_flushes_equals_a_plain_count(small_levels: None) -> None:
    rng = np.random.default_rng(5)
    table = SparseCounts()
    reference: Counter[int] = Counter()
    rewards: Counter[int] = Counter()
    merges = 0
    for step in range(6000):
        key = int(rng.integers(0, 3000 if step < 4000 else 9000))
        r = int(rng.random() < 0.2)
        table.add(key, 1, r, 0)
        reference[key] += 1
        rewards[key] += r
        merges += any(m is not None for m in table._into)
        if step % 97 == 0:
            probe = rng.integers(0, 9000, size=50)
            got = table.get_many(probe)
            assert got[:, 0].tolist() == [reference[int(k)] for k in probe]
            assert got[:, 1].tolist() == [rewards[int(k)] for k in probe]
            assert table.get(int(probe[0]))[0] == reference[int(probe[0])]
            assert table.count_range(1000, 5000) == sum(1 for k in reference if 1000 <= k < 5000)
            assert table.keys_in(0, 9000).tolist() == sorted(reference)
    assert merges > 100  # the slices of merges under way were read many times
    keys, vals = table.arrays()
    assert keys.tolist() == sorted(reference)
    assert vals[:, 0].tolist() == [reference[k] for k in sorted(reference)]


def test_a_batch_between_flushes_finishes_the_merges_first(small_levels: None) -> None:
    rng = np.random.default_rng(6)
    table = SparseCounts()
    reference: Counter[int] = Counter()
    for round_ in range(30):
        for key in rng.integers(0, 5000, size=300).tolist():
            table.add(key, 1, 0, 0)
            reference[key] += 1
        batch = np.unique(rng.integers(0, 5000, size=200 + 50 * round_))
        table.merge(batch, np.ones((len(batch), 3), dtype=np.int64))
        for key in batch.tolist():
            reference[key] += 1
    keys, vals = table.arrays()
    assert keys.tolist() == sorted(reference)
    assert vals[:, 0].tolist() == [reference[k] for k in sorted(reference)]


def test_sliced_merge_equals_a_merge_at_once() -> None:
    rng = np.random.default_rng(7)
    old = np.unique(rng.integers(0, 10_000, size=3000))
    new = np.unique(rng.integers(-50, 10_050, size=700))
    ov = rng.integers(0, 9, size=(len(old), 3))
    nv = rng.integers(0, 9, size=(len(new), 3))
    whole = counts_module._merged(old, ov, new, nv)
    for quota in (1, 7, 500, 10_000):
        merge = SlicedMerge((old, ov), (new, nv), quota, counts_module._merged)
        keys, vals = merge.finish()
        assert np.array_equal(keys, whole[0]) and np.array_equal(vals, whole[1])


def test_step_by_step_model_through_every_level_equals_the_batch_fold(small_levels: None) -> None:
    rng = np.random.default_rng(8)
    a = rng.integers(0, 4, size=4000)
    s = rng.integers(0, 5, size=4001)
    inc = SMCModel(4, 5, (1, 2, 3), belief=None)
    inc.reset(int(s[0]))
    for step, (act, obs) in enumerate(zip(a.tolist(), s[1:].tolist(), strict=True)):
        inc.step(act, obs, reward=1 if step % 7 == 0 else 0)
        inc.select(rng)  # the rows are read at every step, as the service does
    bat = SMCModel(4, 5, (1, 2, 3), belief=None)
    bat.reset(int(s[0]))
    bat.extend(a, s[1:], [1 if step % 7 == 0 else 0 for step in range(4000)])
    for h in (1, 2, 3):
        x, y = inc.smc_table(h), bat.smc_table(h)
        assert all(np.array_equal(x[k], y[k]) for k in x)
        assert inc.n_contexts(h) == bat.n_contexts(h)
    assert inc.stats() == bat.stats()


def test_rows_split_their_index_and_keep_every_count() -> None:
    rows = Rows(3)
    bases = list(range(0, 3 * (SPLIT + 500), 3))
    for k, base in enumerate(bases):
        i = rows.new(base)
        rows.chunks[i >> SHIFT][(i & LOW) * 3 + k % 3] += k
    assert rows.mod > 1 and len(rows) == len(bases)
    for k, base in enumerate(bases):
        want = [0, 0, 0]
        want[k % 3] = k
        assert rows.get(base) == want
    built = Rows.build(
        3, np.array(bases, dtype=np.int64), np.array([rows.get(b) for b in bases], dtype=np.int64)
    )
    assert all(built.get(b) == rows.get(b) for b in bases) and built.get(1) is None
    assert sorted(built) == bases
