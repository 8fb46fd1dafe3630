"""Fig. 3 at the quick size: the trends the paper claims, and the log recomputes them."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import pytest

from sensorimotor.experiments.fig3 import Fig3Settings
from sensorimotor.store.replay import replay
from tests.experiments.conftest import Run


def test_object_specific_share_grows_with_history_length(quick: Run) -> None:
    res = quick("fig3")
    shares = [v["mean"] for v in res["summary"]["specificity_share"].values()]
    assert len(shares) == 6
    assert all(b >= a for a, b in itertools.pairwise(shares)), shares
    assert shares[-1] > shares[0]
    assert all(res["summary"]["specificity_grows_with_h"])


def test_the_agent_follows_the_pole_far_better_than_chance(quick: Run) -> None:
    s = quick("fig3")["summary"]
    assert s["in_view_share"]["mean"] > 4 * s["baseline_in_view_share"]["mean"]
    assert s["passes"] >= 1


def test_panels_are_probabilities_coloured_by_object(quick: Run) -> None:
    panels = quick("fig3")["figure"]["panels"]
    for a, rows in enumerate(panels["p"]):
        for s, row in enumerate(rows):
            seen = [k for k in panels["where"][a][s] if k]
            assert abs(sum(row) - 1.0) < 1e-3 if seen else sum(row) == 0
    assert panels["cells"]["wall"] > 0  # graded readings come from the wall alone


def test_the_log_replays_to_the_counts_and_decisions(quick: Run) -> None:
    res = quick("fig3")
    assert res["summary"]["verify_share"]["min"] == 1.0
    run = res["runs"][0]
    result = replay(
        res["log"],
        run=run["run"],
        upto=run["explore_upto_seq"],
        histories=tuple(res["settings"]["specificity_histories"]),
        belief=None,
        progress=False,
    )
    (agent,) = result.fold.summary()["agents"]
    for h, row in run["smcs_after_explore"].items():
        assert agent["histories"][h]["smcs"] == row["all"]
        for obj in ("pole", "wall"):
            assert agent["objects"][obj][h] == row[obj]


def test_the_files_are_written(quick: Run) -> None:
    res = quick("fig3")
    assert Path(res["log"]).exists() and Path(res["json"]).exists()
    names = sorted(Path(p).name for p in res["figures"])
    assert names == ["fig3b.png", "fig3c.png", "fig3d.png"]


def test_fig3_takes_the_strategies_of_learning_and_following(quick: Run) -> None:
    res = quick("fig3", learn_strategy="schema", follow_strategy="schema", seeds=(0,))
    assert res["settings"]["follow_strategy"] == "schema"
    assert res["summary"]["verify_share"]["mean"] == 1.0
    with pytest.raises(ValueError, match="unknown strategy"):
        dataclasses.replace(Fig3Settings(), follow_strategy="greedy").total_steps()
