"""The issue-16 studies at their quick size: baselines on the pusher, the twins world."""

from __future__ import annotations

import itertools

import pytest

from sensorimotor.experiments.baselines import BaselineSettings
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


def test_recognition_baselines_score_every_evidence_and_integration(quick: Run) -> None:
    res = quick("recognition")
    summary = res["summary"]
    evidence = ("sensor", "action", "smc1", "smc2", "smc3", "mix")
    assert set(summary) == {f"{e}:{i}" for e in evidence for i in ("w5", "w10", "w20", "leaky")}
    curve = res["figure"]["survival"]["smc1:w10"]
    assert len(curve) == 30 and all(a >= b for a, b in itertools.pairwise(curve))
    assert summary["sensor:w10"]["presentations"] == 10  # 2 seeds x (6 - the first)
