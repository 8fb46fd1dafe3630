"""Figs. 4, 5 and 6 at the quick size: shapes, the claimed trends, the log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sensorimotor.experiments.plots import draw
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


def test_fig5_latency_counts_the_never_recognised_as_censored(quick: Run) -> None:
    res = quick("fig5")
    s = res["summary"]
    censored_somewhere = False
    for h in map(str, res["settings"]["histories"]):
        fit = s[h]["latency"]
        n = s[h]["presentations"]
        # a presentation not recognised at its end is censored at its length, not dropped
        assert fit["n"] == n and fit["events"] + fit["censored"] == n
        assert fit["censored"] == s[h]["not_recognised"] == round(n * (1 - s[h]["accuracy"]))
        assert sum(r["scores"][h]["latency"]["censored"] for r in res["runs"]) == fit["censored"]
        censored_somewhere |= fit["censored"] > 0
        steps = res["settings"]["presentation_steps"]
        assert 0 < fit["restricted_mean"] <= steps and fit["horizon"] == steps
        times = [t for t, _ in fit["curve"]]
        assert times == sorted(times) and max(times) <= steps
        if fit["median"] is not None:
            assert 1 <= fit["median"] <= steps
        assert "steps_to_recognition" not in s[h]  # no mean over the recognised only
    assert censored_somewhere  # the quick preset has presentations never recognised
    assert set(s["paired"]) == {"2-1", "3-1"}


def test_fig5_survival_figure(quick: Run, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    names = [p.name for p in draw(quick("fig5"), tmp_path)]
    assert names == ["fig5.png", "fig5_accuracy.png", "fig5_survival.png"]
    assert (tmp_path / "fig5_survival.png").stat().st_size > 0


def test_fig6_times_as_survival_and_the_ratio_by_seed(quick: Run) -> None:
    res = quick("fig6")
    s, run = res["summary"], res["runs"][0]
    for label in ("can", "box"):
        fit = s["survival"][label]
        reached = run["class_steps_to_exploitation"][label]
        assert fit["n"] == 1 and fit["censored"] == (reached is None)
        assert run["class_steps"][label] <= res["settings"]["steps"]
    assert s["mastery"]["censored"] == (run["mastery_step"] is None)
    ratio = s["can_box_ratio"]
    assert ratio["held_out"]["seeds"] == [0] and ratio["tuning"]["seeds"] == []


def test_held_out_seeds_are_reported_apart() -> None:
    from sensorimotor.experiments.fig6 import held_out

    out = held_out({0: 4.0, 1: 2.0, 2: 3.0, 3: None}, tuned_on=(0,))
    assert out["tuning"]["seeds"] == [0] and out["tuning"]["mean"] == 4.0
    assert out["held_out"]["seeds"] == [1, 2, 3]
    assert out["held_out"]["mean"] == 2.5 and out["held_out"]["missing"] == 1
    assert out["all"]["mean"] == 3.0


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
