"""The active-perception study at its quick size: every arm scored on every presentation, the
strategy's belief the agent's swap filter, and a log whose decisions ``sct replay --verify``
recomputes 100 % (with and without other history lengths)."""

from __future__ import annotations

import json

import pytest

from sensorimotor.cli.main import main
from sensorimotor.experiments.active import ARMS, ActiveSettings, strategy_name
from tests.experiments.conftest import Run
from tests.services.test_verify_logs import verified


def test_the_quick_run_scores_every_arm_and_its_log_verifies(
    quick: Run, capsys: pytest.CaptureFixture[str]
) -> None:
    res = quick("active")
    settings = ActiveSettings.quick()
    for world in settings.worlds:
        s = res["summary"][world]
        scored = len(settings.seeds) * (settings.presentations(world) - 1)
        for arm in ARMS:
            km = s["arms"][arm]["km"]
            assert km["n"] == scored and km["events"] + km["censored"] == scored
            assert 0 <= s["arms"][arm]["miss_rate"]["mean"] <= 1
        # the strategy keeps the very filter the agent's model keeps (same hazard, h)
        assert s["check"]["active"]["mean"] == 1.0
        assert s["check"]["active2"]["mean"] == 1.0
        ratio = s["paired"]["active+bayes vs schema+window"]["median_ratio"]
        assert ratio["seeds"] == list(settings.seeds) and ratio["ratio"] > 0
        assert s["hazard"] == pytest.approx(1 / settings.presentation_steps(world))
    assert verified(res["log"], capsys)["share"] == 1.0
    # the swap filter is a replay's belief too, for any history lengths
    for extra in ([], ["--history", "2"]):
        capsys.readouterr()
        args = ["replay", "--db", res["log"], "--belief", "bayes", "--hazard", "0.1", "--json"]
        assert main([*args, *extra]) == 0
        agents = json.loads(capsys.readouterr().out)["agents"]
        beliefs = [b for a in agents for b in a["belief"].values() if b]
        assert beliefs and all(sum(b.values()) == pytest.approx(1.0) for b in beliefs)


def test_settings_are_checked_and_named() -> None:
    with pytest.raises(ValueError, match="world 'arena'"):
        ActiveSettings(worlds=("arena",)).total_steps()
    with pytest.raises(ValueError, match="hazard"):
        ActiveSettings(hazard_scale=20.0).total_steps()
    name = strategy_name("active2", ActiveSettings(), "twins")
    assert name.startswith("active:depth=2,") and "hazard=0.03333333333333333" in name
