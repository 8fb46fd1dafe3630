"""The in-process training harness of the pusher (experiments.training)."""

from __future__ import annotations

import functools

import pytest

from sensorimotor.adapters.sim.observer import PusherObserver
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.experiments.training import (
    _Exploitation,
    summarize,
    train_pusher,
    train_pusher_seeds,
)


def test_same_seed_same_figures_and_the_figures_add_up() -> None:
    first = train_pusher(700, seed=3, window=300)
    assert first == train_pusher(700, seed=3, window=300)
    assert first != train_pusher(700, seed=4, window=300)
    assert [w["end"] for w in first["windows"]] == [300, 600, 700]
    pushed = sum(n for sides in first["pushes"].values() for n in sides.values())
    assert sum(w["pushes"] for w in first["windows"]) == pushed
    assert sum(w["rewards"] for w in first["windows"]) == first["rewards"]
    assert sum(sum(w["modes"].values()) for w in first["windows"]) == 700
    assert first["correct_side"] == {"can": "right", "box": "left"}
    assert set(first["smcs"]) == {1, 2, 3}
    assert first["smcs"][1] <= first["smcs"][2] <= first["smcs"][3]


def test_the_pusher_learns_to_sort_cans_right_and_boxes_left() -> None:
    # an honest bar for a short run: over seeds 0-7 the share of the last 4,000 of 20,000 steps
    # lies between 0.83 and 0.93 (it passes 0.98 once exploitation has set in, near 25,000)
    figures = train_pusher(20_000, seed=0, window=4_000)
    first, last = figures["windows"][0], figures["windows"][-1]
    assert last["share"] >= 0.8
    assert last["pushes"] > 2 * first["pushes"]


def test_exploitation_starts_when_half_the_recent_decisions_are_for_reward() -> None:
    watch = _Exploitation(window=4, share=0.5)
    for step, (label, rewarding) in enumerate(
        [("can", False), ("box", True), ("can", False), ("can", True), ("box", True)], start=1
    ):
        watch.observe(label, rewarding, step)
    assert watch.start == {}  # no class has 4 decisions yet
    watch.observe("can", True, 6)  # can: F F T T
    assert watch.start == {"can": 6} and watch.start_class_steps == {"can": 4}
    watch.observe("can", False, 7)
    assert watch.start == {"can": 6}  # the first time counts


def test_seeds_are_summarised() -> None:
    make = functools.partial(PusherWorld, observer=PusherObserver())
    result = train_pusher_seeds(300, [0, 1], make_world=make, window=100)
    assert [run["seed"] for run in result["runs"]] == [0, 1]
    summary = result["summary"]
    assert summary == summarize(result["runs"])
    assert summary["exploitation_share"]["missing"] == 2  # far too short to get there
    assert summary["exploitation_start"]["can"]["mean"] is None


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError):
        train_pusher(10, window=0)
    with pytest.raises(ValueError):
        train_pusher(10, exploit_share=0.0)


def test_classes_without_a_rule_have_no_correct_side_and_are_not_counted() -> None:
    classes = ("can", "box", "triangle", "small can", "large can")
    figures = train_pusher(1500, seed=1, world=PusherWorld(classes=classes), window=1500)
    assert set(figures["correct_side"]) == {"can", "box"}
    assert set(figures["exploitation_start"]) == {"can", "box"}
    ruled = sum(n for label in ("can", "box") for n in figures["pushes"][label].values())
    assert figures["windows"][0]["pushes"] == ruled
    assert sum(figures["pushes"]["triangle"].values()) > 0  # pushed, but not counted
