"""The issue-16 studies at their quick size: baselines on the pusher, the twins world."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sct_model import BeliefConfig, SMCModel
from sensorimotor.experiments.baselines import BaselineSettings
from sensorimotor.experiments.common import paired_differences, with_belief
from sensorimotor.experiments.nullmodel import shares
from tests.experiments.conftest import Run


def test_baselines_tune_on_their_own_seeds_and_report_every_strategy(quick: Run) -> None:
    res = quick("baselines")
    rows = {c["strategy"]: c for c in res["summary"]["conditions"]}
    assert set(rows) == {"random", "schema", "count", "ucb", "qlearning", "sarsa"}
    assert res["summary"]["chosen"]["qlearning"] in [
        t["strategy"] for t in res["summary"]["tuning"]["qlearning"]
    ]
    assert all(r["accuracy"]["n"] + r["accuracy"]["missing"] == 2 for r in rows.values())
    # the count strategy and Q-learning sort well above a random policy even this early
    assert rows["count"]["accuracy"]["mean"] > 0.8 > rows["random"]["accuracy"]["mean"]
    runs = [r["run"] for rs in res["runs"].values() for r in rs]
    assert len(runs) == len(set(runs)) == 12


def test_baselines_run_the_mixture_schema_when_named(quick: Run) -> None:
    res = quick("baselines", strategies=("schema", "mixture"))
    rows = {c["strategy"]: c for c in res["summary"]["conditions"]}
    assert set(rows) == {"schema", "mixture"}
    assert res["summary"]["chosen"]["mixture"] == "mixture"
    assert rows["mixture"]["accuracy"]["n"] == 2


def test_baseline_settings_refuse_a_bad_grid() -> None:
    with pytest.raises(ValueError, match="allowed"):
        BaselineSettings(td_grid=("2/0.1",)).total_steps()
    with pytest.raises(ValueError, match="allowed"):
        BaselineSettings(strategies=("dqn",)).total_steps()


def test_in_the_twins_world_the_contingencies_name_the_object(quick: Run) -> None:
    res = quick("twins")
    acc = res["summary"]["accuracy"]
    assert acc["smc1"]["last"]["pair"]["mean"] > acc["sensor"]["last"]["pair"]["mean"] + 0.2
    assert res["summary"]["chance"] == {"all": 0.25, "pair": 0.5}


def test_the_twins_study_scores_the_models_mixture_belief_paired_by_seed(quick: Run) -> None:
    res = quick("twins")
    acc = res["summary"]["accuracy"]
    hs = ("smc1", "smc2", "smc3")
    assert list(acc) == ["sensor", "action", "ngram1", "ngram2", "ngram3", "hmm", *hs, "belief_mix"]
    marks = [(mark, w) for mark in ("score", "last") for w in ("all", "pair")]
    for mark, w in marks:
        v = acc["belief_mix"][mark][w]
        assert v["n"] == 2 and 0.0 <= v["min"] <= v["mean"] <= v["max"] <= 1.0
    # the mixture recognises far above chance already at the quick size, as h = 1 does
    assert acc["belief_mix"]["last"]["pair"]["mean"] > acc["sensor"]["last"]["pair"]["mean"] + 0.2
    # the copy that carries the mixture belief names what the agent's own belief names per h
    assert set(res["check"]) == set(hs)
    assert all(c["min"] == 1.0 and c["n"] == 2 for c in res["check"].values())
    paired = res["paired"]
    assert set(paired) == {f"belief_mix-{e}" for e in (*hs, "best")}
    for key, row in paired.items():
        e = key.removeprefix("belief_mix-")
        for mark, w in marks:
            other = row["against"][mark][w]
            per_seed = [r["accuracy"]["belief_mix"][mark][w] - r["accuracy"][other][mark][w]
                        for r in res["runs"]]  # fmt: skip
            assert row[mark][w]["n"] == 2 and -1.0 <= row[mark][w]["mean"] <= 1.0
            assert row[mark][w]["mean"] == pytest.approx(sum(per_seed) / 2)
            if e == "best":  # the h with the highest mean on this measure
                top = max(acc[h][mark][w]["mean"] for h in hs)
                assert acc[row["against"][mark][w]][mark][w]["mean"] == top
            else:
                assert row["against"][mark][w] == e
    assert res["settings"]["prior"] == 2.0


def test_paired_differences_take_the_best_other_after_the_fact() -> None:
    values = {"mine": [0.5, 0.7, 0.9], "a": [0.4, 0.6, 0.8], "b": [0.7, 0.7, 0.7]}
    diffs, best = paired_differences(values, "mine", ["a", "b"])
    assert best == "b" and set(diffs) == {"a", "b", "best"}
    assert diffs["a"]["mean"] == pytest.approx(0.1) and diffs["a"]["sd"] == pytest.approx(0.0)
    assert diffs["best"] == diffs["b"] and diffs["b"]["mean"] == pytest.approx(0.0)
    assert diffs["b"]["ci95"][0] < 0 < diffs["b"]["ci95"][1]
    tied = {**values, "b": list(values["a"])}  # a tie goes to the first named
    assert paired_differences(tied, "mine", ["a", "b"])[1] == "a"
    assert paired_differences(tied, "mine", ["b", "a"])[1] == "b"
    assert paired_differences(values, "mine", ["a", "b"], lower_is_better=True)[1] == "a"
    with pytest.raises(ValueError, match="at least one"):
        paired_differences(values, "mine", [])
    with pytest.raises(ValueError):  # seeds must pair up
        paired_differences({"mine": [1.0], "a": [1.0, 2.0]}, "mine", ["a"])


def test_with_belief_copies_the_counts_and_changes_only_the_belief() -> None:
    model = SMCModel(2, 3, (1, 2))
    model.reset(0)
    for t in range(40):
        model.step(t % 2, (t * 7) % 3, obj="x" if t < 20 else "y")
    copy = with_belief(model, BeliefConfig(window=5, mixture=True))
    assert copy.belief_config == BeliefConfig(window=5, mixture=True)
    assert model.belief_config == BeliefConfig() and not model.mixture_belief
    assert [copy.n_smcs(h, o) for h in (1, 2) for o in "xy"] == [
        model.n_smcs(h, o) for h in (1, 2) for o in "xy"
    ]
    assert copy.total_steps == model.total_steps == 40 and model.n_smcs(1, "x") > 0
    copy.reset(0)
    model.reset(0)
    for t in range(8):
        copy.step(t % 2, (t * 7) % 3)
    assert set(copy.belief_values("mix")) == {"x", "y"}
    assert copy.total_steps == 48 and model.total_steps == 40  # the copy counts alone


def test_recognition_baselines_score_every_evidence_and_integration(quick: Run) -> None:
    res = quick("recognition")
    summary = res["summary"]
    readers = ("ngram1", "ngram2", "ngram3", "hmm")
    evidence = ("sensor", "action", *readers, "smc1", "smc2", "smc3", "mix", "belief_mix")
    integrations = ("w5", "w10", "w20", "leaky")
    assert set(summary) == {f"{e}:{i}" for e in evidence for i in integrations}
    # latency as survival: the misses are the censored, the Kaplan-Meier median the pooled one
    for m, v in summary.items():
        km = v["km"]
        assert km["n"] == 10 and km["censored"] == round(10 * v["misses"]["mean"]), m
        assert km["median"] == v["pooled_median"], m  # censoring only at the last step
        assert ("restricted_mean" in v) == m.endswith(":w10")
    curve = res["figure"]["survival"]["smc1:w10"]
    assert len(curve) == 30 and all(a >= b for a, b in itertools.pairwise(curve))
    assert summary["sensor:w10"]["presentations"] == 10  # 2 seeds x (6 - the first)
    assert len(res["figure"]["survival"]["belief_mix:leaky"]) == 30
    # the model's own single-h beliefs (the copies that carry the mixture belief) name what
    # the study's smc evidence names, step for step (but for a rare near tie)
    assert set(res["check"]) == {f"smc{h}:{i}" for h in (1, 2, 3) for i in integrations}
    assert all(c["min"] >= 0.95 for c in res["check"].values())
    assert sum(c["mean"] for c in res["check"].values()) / len(res["check"]) > 0.99
    paired = res["paired"]
    assert set(paired) == {f"belief_mix-{e}:{i}" for e in ("smc1", "smc2", "smc3", "best")
                           for i in integrations}  # fmt: skip
    row = paired["belief_mix-smc1:w10"]
    at10 = [r["methods"]["belief_mix:w10"]["at10"] - r["methods"]["smc1:w10"]["at10"]
            for r in res["runs"]]  # fmt: skip
    assert row["at10"]["mean"] == pytest.approx(sum(at10) / 2) and row["at10"]["n"] == 2
    best = paired["belief_mix-best:w10"]["against"]
    assert set(best) == {"at10", "at_end", "misses"}
    assert all(e in ("smc1", "smc2", "smc3") for e in best.values())
    fewest = min(("smc1", "smc2", "smc3"), key=lambda e: summary[f"{e}:w10"]["misses"]["mean"])
    assert (
        summary[f"{best['misses']}:w10"]["misses"]["mean"]
        == summary[f"{fewest}:w10"]["misses"]["mean"]
    )


def test_the_null_model_keeps_the_data_and_breaks_the_labels(quick: Run) -> None:
    res = quick("nullmodel")  # the run itself checks the shares against the model's
    shares = res["summary"]["shares"]
    assert set(shares) == {"1", "2", "3", "4", "5", "6"}
    assert shares["1"]["real"]["mean"] > shares["1"]["null"]["mean"]
    assert all(v["null"]["mean"] > 0.5 for v in shares.values())  # sparsity alone


def test_shares_count_smcs_seen_with_one_object_only() -> None:
    s = np.array([0, 1, 0, 1, 0, 1], dtype=np.int64)
    a = np.array([0, 0, 0, 0, 0], dtype=np.int64)
    # steps 1..4 give the keys (s(t-1), s(t), s(t+1)) 010, 101, 010, 101 (step 0: no context)
    both = np.array([-1, 0, 0, 1, 1], dtype=np.int64)  # each key seen with both objects
    assert shares(s, a, both, 1, 2, 1) == pytest.approx(0.0)
    apart = np.array([-1, 0, 1, 0, 1], dtype=np.int64)  # 010 with 0 only, 101 with 1 only
    assert shares(s, a, apart, 1, 2, 1) == pytest.approx(1.0)
    half = np.array([-1, 0, 0, 0, -1], dtype=np.int64)  # an unlabelled step counts for none
    assert shares(s, a, half, 1, 2, 1) == pytest.approx(1.0)
    mixed = np.array([-1, 0, 0, 0, 1], dtype=np.int64)
    assert shares(s, a, mixed, 1, 2, 1) == pytest.approx(0.5)


def test_prediction_scores_every_h_and_the_mixture_never_infinite(quick: Run) -> None:
    res = quick("prediction")
    for name in ("schema", "random"):
        bits = res["summary"][name]["bits"]
        kt = {"h1", "h2", "h3", "action", "mixture"}
        assert set(bits) == kt | {f"{fam}{h}" for fam in ("add01_", "chain") for h in (1, 2, 3)}
        assert all(0 < bits[k]["mean"] <= 2.33 for k in kt)  # log2(5) at most (KT)
        # the shrinkage chain backs off to p(s' | a): never worse than an unseen context
        assert all(0 < bits[f"chain{h}"]["mean"] < 2.33 for h in (1, 2, 3))
        assert all(math.isfinite(bits[f"add01_{h}"]["mean"]) for h in (1, 2, 3))
        # early on the schema takes actions untried in their h = 3 context: unseen ones
        assert res["summary"]["schema"]["seen_share"]["3"]["mean"] < 0.05
    # the share of possible SMCs observed, every 500 steps: it grows, and is smallest at h = 3
    share = res["summary"]["schema"]["smc_share"]
    assert share["steps"] == [500, 1000, 1500, 2000]
    h3 = [v["mean"] for v in share["3"]]
    assert all(0 < x < y for x, y in itertools.pairwise(h3))
    assert share["1"][-1]["mean"] > share["2"][-1]["mean"] > h3[-1]
    run = res["runs"]["schema"][0]
    assert len(run["smc_share"]["3"]) == 4


def test_every_experiment_has_its_figures() -> None:
    from sensorimotor.experiments import NAMES
    from sensorimotor.experiments.plots import DRAWERS

    assert set(NAMES) == set(DRAWERS)
