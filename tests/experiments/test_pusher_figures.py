"""Figs. 4, 5 and 6 at the quick size: shapes, the claimed trends, the log."""

from __future__ import annotations

import numpy as np

from sensorimotor.store.replay import replay
from tests.experiments.conftest import Run


def test_fig4_panels_leave_impossible_actions_empty(quick: Run) -> None:
    fig = quick("fig4")["figure"]
    n = np.array(fig["n"])
    assert n.shape == (2, 4, 8, 5, 5)
    # arm up/down actions that are impossible in an arm state: never taken
    assert n[:, 0, 4].sum() == n[:, 0, 6].sum() == 0  # both up: no raising
    assert n[:, 3, 5].sum() == n[:, 3, 7].sum() == 0  # both down: no lowering
    p = np.array(fig["p"])
    rows = n.sum(-1) > 0
    assert np.allclose(p.sum(-1)[rows], 1.0, atol=1e-3)


def test_fig4_the_box_face_repeats_even_more_than_the_can(quick: Run) -> None:
    s = quick("fig4")["summary"]
    assert s["box"]["p_even_repeat"]["mean"] > s["can"]["p_even_repeat"]["mean"]


def test_fig5_belief_favours_the_presented_object_after_a_swap(quick: Run) -> None:
    s = quick("fig5")["summary"]
    h1 = s["1"]
    assert h1["accuracy"] >= 0.7
    assert h1["accuracy_by_step"][-1] > h1["accuracy_by_step"][0] + 0.3  # it follows the swap


def test_fig6_runs_of_rewards_and_the_smc_share(quick: Run) -> None:
    res = quick("fig6")
    run = res["runs"][0]
    assert set(run["longest_reward_run_by_class"]) == {"can", "box"}
    assert len(run["window_ends"]) == res["settings"]["steps"] // res["settings"]["window"]
    share = run["smc_share"]
    assert share["paper_count"] == 5**4 * 8**3 and share["model_count"] == 5**5 * 8**4
    assert 0 < share["of_model_count"] < share["of_paper_count"]
    # the log folds into the model that was measured
    (agent,) = replay(res["log"], belief=None, progress=False).fold.summary()["agents"]
    assert {h: v["smcs"] for h, v in agent["histories"].items()} == run["smcs"]
    assert agent["objects"] == run["smcs_per_object"]


def test_reward_runs_per_class_break_on_a_change_of_class() -> None:
    from sensorimotor.experiments.training import _Window

    window = _Window()
    for label, feedback in [("can", 1), ("can", 1), ("box", 1), ("box", 1), ("box", 1)]:
        window.reward_run(label, feedback)
    window.reward_run("box", 0)
    window.reward_run("can", 1)
    assert window.longest_by_class == {"can": 2, "box": 3}
    assert window.longest_run == 5
    assert window.figures(7)["longest_reward_run_by_class"] == {"can": 2, "box": 3}
