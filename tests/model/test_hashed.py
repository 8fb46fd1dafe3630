"""History lengths whose context codes pass int64 (h = 11.. with the pusher's 8 actions and
5 readings): contexts keyed by checked hashed ids count exactly as a plain reference count,
step by step and in batches alike, collisions of the hash included."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sct_model import Fold, SMCModel, hashed
from sct_model.context import KeySpace, KeyWidthError
from sct_model.hashed import HashedContexts
from sensorimotor.store.snapshots import decode_snapshot, encode_snapshot
from tests.model.logs import random_log
from tests.model.test_fold import fold_columns, same_models
from tests.model.test_model import brute_force

LONG = (1, 2, 3, 12, 16, 20)


def walk(seed: int, steps: int, n_a: int = 8, n_s: int = 5) -> tuple[list[int], list[int]]:
    """A walk with repeats (so that long contexts recur) and noise (so that many do not)."""
    rng = np.random.default_rng(seed)
    sensors = [int(rng.integers(n_s))]
    actions: list[int] = []
    for t in range(steps):
        a = t % n_a if rng.random() < 0.7 else int(rng.integers(n_a))
        actions.append(a)
        sensors.append((sensors[-1] + a) % n_s if rng.random() < 0.8 else int(rng.integers(n_s)))
    return sensors, actions


def decoded(m: SMCModel, h: int) -> dict[tuple[object, ...], int]:
    table = m.smc_table(h)
    out: dict[tuple[object, ...], int] = {}
    for c, a, s, n in zip(table["context"], table["a"], table["s_next"], table["n"], strict=True):
        out[(m.decode_context(h, int(c)), int(a), int(s))] = int(n)
    return out


def test_the_pusher_keys_every_history_length_up_to_20() -> None:
    ks = KeySpace.create(8, 5, tuple(range(1, 21)))
    assert ks.hashed == (False,) * 10 + (True,) * 10
    ends = [o + n * 8 for o, n in zip(ks.offsets, ks.slots, strict=True)]
    assert all(end <= nxt for end, nxt in zip(ends, ks.offsets[1:], strict=False))
    assert ends[-1] * 5 <= 2**63 - 1 and min(ks.slots[10:]) >= 2**40
    # where all codes fit, the layout is the one of every earlier log and snapshot
    assert KeySpace.create(8, 5, (1, 2, 3)).offsets == (0, 1600, 65600)


@pytest.mark.parametrize("h", range(12, 21))
def test_counts_at_h_12_to_20_equal_a_brute_force_count(h: int) -> None:
    sensors, actions = walk(h, 1500)
    m = SMCModel(8, 5, histories=(1, h), belief=None)
    m.reset(sensors[0])
    for a, s in zip(actions, sensors[1:], strict=True):
        m.step(a, s)
    assert m.keys.hashed == (False, True)
    assert decoded(m, h) == brute_force(sensors, actions, h)
    assert decoded(m, 1) == brute_force(sensors, actions, 1)
    assert m.n_smcs(h) == len(brute_force(sensors, actions, h))
    ss, aa = m.decode_context(h, m.context(h))  # type: ignore[arg-type]
    assert list(ss) == sensors[::-1][: h + 1] and list(aa) == actions[::-1][:h]


def run_both(inc: SMCModel, bat: SMCModel, sensors: list[int], actions: list[int]) -> None:
    rng = np.random.default_rng(0)
    inc.reset(sensors[0])
    bat.reset(sensors[0])
    rewards = [1 if t % 5 == 0 else 0 for t in range(len(actions))]
    for a, s, r in zip(actions, sensors[1:], rewards, strict=True):
        inc.step(a, s, r)
        inc.select(rng)
    for lo, hi in ((0, 7), (7, 300), (300, len(actions))):
        bat.extend(actions[lo:hi], sensors[lo + 1 : hi + 1], rewards[lo:hi])
    for h in inc.histories:
        x, y = inc.smc_table(h), bat.smc_table(h)
        assert all(np.array_equal(x[k], y[k]) for k in x)
        assert decoded(inc, h) == brute_force(sensors, actions, h)
        assert inc.context(h) == bat.context(h)
        assert inc.n_contexts(h) == bat.n_contexts(h)
    assert inc.stats() == bat.stats()


def test_step_by_step_and_batch_folds_agree_at_long_histories() -> None:
    sensors, actions = walk(3, 2000)
    run_both(SMCModel(8, 5, LONG, belief=None), SMCModel(8, 5, LONG, belief=None), sensors, actions)


def test_colliding_hashes_probe_alike_step_by_step_and_in_batches() -> None:
    """With a few dozen ids for hundreds of contexts' hashes, collisions are the rule: the
    ids differ from the hash's, but the counts stay exact and equal on both paths."""
    sensors, actions = walk(4, 900)
    inc, bat = SMCModel(8, 5, LONG, belief=None), SMCModel(8, 5, LONG, belief=None)
    for m in (inc, bat):
        for contexts in m.contexts:
            if contexts is not None:
                contexts.slots = 1009  # a prime above the 900 contexts at most
    run_both(inc, bat, sensors, actions)
    contexts = inc.contexts[-1]
    assert contexts is not None
    ids = contexts.state()[0]
    starts = contexts.starts(contexts.state()[1])
    assert np.count_nonzero(ids != starts) > 50  # many contexts probed past their start


def test_assign_many_equals_assign_one_by_one() -> None:
    rng = np.random.default_rng(9)
    one, many = (HashedContexts(14, 8, 5, 211) for _ in range(2))
    for batch in range(5):
        words = rng.integers(0, 3, size=(40, one.width))
        words[::3] = words[0]  # repeats within the batch
        got = many.assign_many(words)
        want = [one.assign(tuple(row)) for row in words.tolist()]
        assert got.tolist() == want, batch
    assert all(np.array_equal(x, y) for x, y in zip(one.state(), many.state(), strict=True))


def test_merges_done_a_slice_per_step_give_the_same_ids(monkeypatch: pytest.MonkeyPatch) -> None:
    """With a merge due every 16 new contexts and spread over 4 steps, lookups during a merge
    read its inputs; the ids, and every count, equal those of a fold that merges at once."""
    sensors, actions = walk(6, 3000)
    at_once = SMCModel(8, 5, LONG, belief=None)
    at_once.reset(sensors[0])
    at_once.extend(actions, sensors[1:])
    monkeypatch.setattr(hashed, "RECENT", 16)
    monkeypatch.setattr(hashed, "SLICES", 4)
    sliced = SMCModel(8, 5, LONG, belief=None)
    sliced.reset(sensors[0])
    merging = 0
    for a, s in zip(actions, sensors[1:], strict=True):
        sliced.step(a, s)
        merging += any(c is not None and c._merge is not None for c in sliced.contexts)
    assert merging > 100  # many steps fell within a merge
    for h in LONG:
        assert decoded(sliced, h) == decoded(at_once, h)
    for mine, theirs in zip(sliced.contexts, at_once.contexts, strict=True):
        if mine is not None and theirs is not None:
            assert all(
                np.array_equal(x, y) for x, y in zip(mine.state(), theirs.state(), strict=True)
            )


def test_a_state_dict_keeps_the_context_ids() -> None:
    sensors, actions = walk(5, 600)
    m = SMCModel(8, 5, LONG)
    m.reset(sensors[0])
    m.extend(actions, sensors[1:])
    back = SMCModel.from_state_dict(m.state_dict())
    for h in LONG:
        assert decoded(back, h) == decoded(m, h)
    back.step(1, 2)
    m.step(1, 2)
    assert all(
        np.array_equal(x, y)
        for x, y in zip(m.smc_table(20).values(), back.smc_table(20).values(), strict=True)
    )


def test_a_fold_at_h_1_to_20_by_events_by_columns_and_from_a_snapshot() -> None:
    log = random_log(6, steps=250, episodes=2, n_actions=8, n_sensors=5)
    hs = tuple(range(1, 21))
    a = Fold(histories=hs)
    a.apply_all(log)
    same_models(a, fold_columns(log, Fold(histories=hs), 7))
    half = Fold(histories=hs)
    half.apply_all(log[: len(log) // 2])
    resumed = decode_snapshot(encode_snapshot(half))  # the store's snapshot encoding
    resumed.apply_all(log[len(log) // 2 :])
    same_models(a, resumed)
    st = next(iter(a.agents.values()))
    assert int(st.model.smc_table(20)["n"].sum()) > 0


def test_history_lengths_a_world_cannot_key_stop_the_fold_naming_the_longest() -> None:
    """Not a refusal of every event of the run (a replay would skip them all and say so only
    at the end): an error that names the history lengths and the longest that fits."""
    log = random_log(7, steps=20, episodes=1, n_actions=4096, n_sensors=4096)
    log[0] = replace(log[0], histories=(1,))  # type: ignore[call-arg]
    why = r"other history lengths: history lengths \(1, 2\).*longest that fits is 1"
    with pytest.raises(KeyWidthError, match=why):
        Fold(histories=(1, 2)).apply_all(log)
    Fold(histories=(1,)).apply_all(log)
