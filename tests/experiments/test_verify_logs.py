"""Every ``sct experiment`` writes a log whose decisions ``sct replay --verify`` recomputes
100 %, with and without ``--history`` (small settings: the log is what is checked)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from sensorimotor.cli.experiment import main as run_experiment
from sensorimotor.experiments import experiment
from tests.services.test_verify_logs import verified

SMALL: dict[str, dict[str, Any]] = {
    "fig3": {"seeds": (0,), "explore_steps": 300, "learn_steps": 300, "search_steps": 100,
             "follow_steps": 60},
    "fig4": {"steps": 600},
    "fig5": {"learn_steps": 600, "presentations": 4},
    "fig6": {"steps": 600, "window": 300},
    "beyond": {"steps": 400, "eval_steps": 200, "presentations": 3,
               "studies": ("sorting", "jitter")},
    "baselines": {"seeds": (0,), "steps": 400, "eval_steps": 200, "tune_steps": 300,
                  "strategies": ("random", "schema", "count", "ucb", "qlearning", "sarsa",
                                 "mixture")},
    "recognition": {"seeds": (0,), "learn_steps": 400, "presentations": 3},
    "prediction": {"seeds": (0,), "learn_steps": 300, "test_steps": 100},
    "nullmodel": {"seeds": (0,), "explore_steps": 300, "permutations": 2},
    "twins": {"seeds": (0,), "learn_steps": 400, "presentations": 3},
    "sensitivity": {"seeds": (0,), "max_steps": 400},
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(SMALL))
def test_the_log_of_every_experiment_verifies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    exp = experiment(name)
    settings = dataclasses.replace(exp.settings.quick(), **SMALL[name])
    results = run_experiment(name, tmp_path, settings, figures=False, progress=False)
    assert verified(results["log"], capsys)["share"] == 1.0
