"""The studies beyond the paper at the quick size, and the count-based strategy."""

from __future__ import annotations

import numpy as np
import pytest

from sct_model import ContextStats
from sct_model.events import RunEvent
from sct_model.exploration import CountBasedExploration
from sensorimotor.experiments.beyond import BeyondSettings
from sensorimotor.experiments.common import spread, wilson
from sensorimotor.experiments.pusher import mastery_step, side_rules
from sensorimotor.store.log import SqlLog
from tests.experiments.conftest import Run


def test_sorting_beats_chance_by_a_clear_margin(quick: Run) -> None:
    res = quick("beyond", studies=("sorting",))
    (count,) = [c for c in res["summary"]["conditions"] if c["strategy"] == "count"]
    assert count["pooled"]["wilson95"][0] > 0.75
    assert count["pushes_per_1000"]["mean"] > 20


def test_mastery_counts_the_never_mastered_and_pairs_by_seed(quick: Run) -> None:
    res = quick("beyond", studies=("sorting",))
    steps = res["settings"]["steps"]
    for c in res["summary"]["conditions"]:
        runs = res["runs"][c["key"]]
        never = sum(r["mastery_step"] is None for r in runs)
        fit = c["mastery"]
        assert (fit["n"], fit["censored"], fit["events"]) == (len(runs), never, len(runs) - never)
        assert fit["horizon"] == steps and 0 < fit["restricted_mean"] <= steps
        if never == 0:  # with one seed the curve falls at its mastery step
            assert fit["median"] == runs[0]["mastery_step"]
        else:
            assert fit["median"] is None
    (paired,) = res["summary"]["paired"].values()
    assert paired["against"] == "schema-k2-h1-3-j1.5-s1" and paired["seeds"] == [0]
    count, schema = (res["runs"][k][0] for k in ("count-k2-h1-3-j1.5-s1", paired["against"]))
    capped = [steps if r["mastery_step"] is None else r["mastery_step"] for r in (count, schema)]
    assert paired["mastery"]["difference"]["mean"] == pytest.approx(capped[0] - capped[1])
    assert paired["mastery"]["ratio"] == pytest.approx(max(capped[0], 1) / max(capped[1], 1))
    assert paired["accuracy"]["mean"] == pytest.approx(count["accuracy"] - schema["accuracy"])


def test_the_log_names_the_strategy_that_decided(quick: Run) -> None:
    res = quick("beyond", studies=("sorting",))
    with SqlLog.open(res["log"], create=False) as log:
        runs = [s.event for s in log.read() if isinstance(s.event, RunEvent)]
    assert {r.run: r.config["strategy"] for r in runs} == {
        "beyond-schema-k2-h1-3-j1.5-s1-s0": "schema",
        "beyond-count-k2-h1-3-j1.5-s1-s0": "count",
    }


def test_conditions_are_distinct_and_studies_name_them() -> None:
    settings = BeyondSettings()
    keys = [c.key for c in settings.conditions()]
    assert len(keys) == len(set(keys))
    studies = settings.study_keys()
    assert "count-k2-h1-3-j1.5-s1" in studies["jitter"] and studies["slip"]
    assert all(k in keys for ks in studies.values() for k in ks)


def test_extra_classes_alternate_sides() -> None:
    rules = side_rules(("can", "box", "triangle", "small can", "large can"))
    assert [r.direction for r in rules.values()] == ["right", "left", "right", "left", "right"]
    assert all(r.arm != r.direction for r in rules.values())


def test_statistics() -> None:
    s = spread([1.0, 2.0, 3.0, None])
    assert s["mean"] == 2.0 and s["n"] == 3 and s["missing"] == 1
    assert s["ci95"] == pytest.approx([2.0 - 4.303 / 3**0.5, 2.0 + 4.303 / 3**0.5])
    lo, hi = wilson(90, 100) or (0.0, 0.0)
    assert lo == pytest.approx(0.826, abs=1e-3) and hi == pytest.approx(0.945, abs=1e-3)
    pushes = [(t, "can", "right", t > 5) for t in range(10)]
    assert mastery_step(pushes, window=4, share=1.0) == 9
    assert mastery_step(pushes, window=20) is None


def _stats(n: list[list[int]], r: list[list[int]], p: list[list[int]]) -> ContextStats:
    return ContextStats(tuple(range(1, len(n) + 1)), n, r, p, [True] * len(n[0]))


def test_count_strategy_tries_untried_actions_at_the_shortest_history_only() -> None:
    rng = np.random.default_rng(0)
    count = CountBasedExploration()
    stats = _stats([[3, 0, 2], [0, 0, 1]], [[0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0]])
    assert count.choose(stats, rng).action == 1
    tried = _stats([[3, 4, 2], [0, 0, 1]], [[3, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0]])
    # untried at h=2, but a reward seen at h=1 for action 0 carries over (shrinkage)
    decision = count.choose(tried, rng)
    assert decision.action == 0 and decision.mode == "reward"


def test_count_strategy_avoids_penalties_and_explores_rarely_tried_actions() -> None:
    rng = np.random.default_rng(0)
    count = CountBasedExploration(bonus=0.3)
    stats = _stats([[5, 5, 5]], [[0, 0, 0]], [[5, 0, 0]])
    picks = {count.choose(stats, rng).action for _ in range(20)}
    assert 0 not in picks
    novel = _stats([[5, 5, 5], [9, 9, 0]], [[0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0]])
    assert count.choose(novel, rng) == count.choose(novel, rng)  # deterministic here
    assert count.choose(novel, rng).action == 2
    assert count.choose(novel, rng).mode == "penalty"  # nothing promises a reward here
    lure = _stats([[20, 20, 20], [20, 20, 0]], [[2, 0, 0], [2, 0, 0]], [[0, 0, 0], [0, 0, 0]])
    decision = count.choose(lure, rng)
    assert decision.action == 2 and decision.mode == "explore"  # the bonus beat a reward
    with pytest.raises(ValueError):
        CountBasedExploration(prior=0)


def test_baselines_mastery_is_censored_and_paired_with_the_schema(quick: Run) -> None:
    res = quick("baselines")
    steps = res["settings"]["steps"]
    s = res["summary"]
    for c in s["conditions"]:
        runs = res["runs"][c["key"]]
        never = sum(r["mastery_step"] is None for r in runs)
        assert c["mastery"]["censored"] == never and c["mastery"]["n"] == len(runs)
        assert c["mastery"]["horizon"] == steps
    assert sorted(s["paired"]) == sorted(
        f"{name}-k2" for name in res["settings"]["strategies"] if name != "schema"
    )
    for key, p in s["paired"].items():
        mine, schema = res["runs"][key], res["runs"]["schema-k2"]
        assert p["seeds"] == [r["seed"] for r in schema] == [r["seed"] for r in mine]
        never = [sum(r["mastery_step"] is None for r in rs) for rs in (mine, schema)]
        assert [p["mastery"]["censored"][k] for k in ("mine", "other")] == never
        capped = [
            [steps if r["mastery_step"] is None else r["mastery_step"] for r in rs]
            for rs in (mine, schema)
        ]
        diffs = [a - b for a, b in zip(*capped, strict=True)]
        assert p["mastery"]["difference"]["mean"] == pytest.approx(sum(diffs) / len(diffs))
