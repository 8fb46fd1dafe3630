"""The planning study at its quick size: paired by seed, mastery as survival, a verified log."""

from __future__ import annotations

import pytest

from sensorimotor.experiments.planning import PlanningSettings
from tests.experiments.conftest import Run
from tests.services.test_verify_logs import verified


def test_the_planner_schema_and_q_learning_share_seeds_and_mastery_is_censored(
    quick: Run, capsys: pytest.CaptureFixture[str]
) -> None:
    res = quick("planning")
    s = res["summary"]
    rows = {c["strategy"]: c for c in s["conditions"]}
    assert set(rows) == {"schema", "qlearning_arm", "planner"}
    # every strategy ran the same seeds (the pairing's premise), the tuned ones on their own
    seeds = {name: [r["seed"] for r in runs] for name, runs in res["runs"].items()}
    assert all(v == [0, 1] for v in seeds.values())
    assert s["chosen"]["planner"] in [t["strategy"] for t in s["tuning"]["planner"]]
    assert s["chosen"]["qlearning_arm"].endswith(",arm=1")
    for name, runs in res["runs"].items():
        never = sum(r["mastery_step"] is None for r in runs)
        assert rows[name]["mastery"]["censored"] == never
        assert rows[name]["mastery"]["n"] == len(runs)
    # Q-learning with arm state sorts above the still-exploring schema even this early
    assert rows["qlearning_arm"]["accuracy"]["mean"] > rows["schema"]["accuracy"]["mean"] + 0.1
    diff = s["paired"]["qlearning_arm"]["accuracy"]["schema"]
    assert diff["n"] == 2 and diff["mean"] == pytest.approx(
        rows["qlearning_arm"]["accuracy"]["mean"] - rows["schema"]["accuracy"]["mean"]
    )
    assert verified(res["log"], capsys)["share"] == 1.0


def test_planning_settings_refuse_a_bad_grid() -> None:
    deep = PlanningSettings(deep_gamma=0.5, deep_optimism=10).grid("planner_deep")
    assert deep == ["planner:arm=1,epsilon=0,gamma=0.5,h=2,optimism=10,prior=1,sweeps=10"]
    with pytest.raises(ValueError, match="allowed"):
        PlanningSettings(planner_grid=("2/0",)).total_steps()
    with pytest.raises(ValueError, match="allowed"):
        PlanningSettings(strategies=("schema", "dqn")).total_steps()
    with pytest.raises(ValueError, match="schema"):
        PlanningSettings(strategies=("planner",)).total_steps()
