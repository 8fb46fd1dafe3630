"""What moves Fig. 6's can/box ratio: the criteria, the cells' worlds, the quick study."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sct_model import Decision
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.experiments.plots import draw
from sensorimotor.experiments.sensitivity import CriteriaTally, parse_cell, world_of
from sensorimotor.experiments.training import StepRecord, train_pusher
from tests.experiments.conftest import Run


def _step(t: int, label: str | None, mode: str, feedback: int) -> StepRecord:
    return StepRecord(t, 0, {}, Decision(0, mode), 0, feedback, {"object": label})


def test_a_share_criterion_counts_the_steps_with_the_class_in_front() -> None:
    tally = CriteriaTally([4], [0.5], [], [], window=100)
    modes = ["explore"] * 6 + ["reward"] * 2  # can: the 8th decision makes 2 of the last 4
    t = 0
    for mode in modes:
        t += 1
        tally(_step(t, "can", mode, 0))
        t += 1
        tally(_step(t, "box", "explore", 0))  # interleaved: the box's steps do not count
    assert tally.met["mode0.5@4"] == {"can": (8, 15)}
    assert tally.class_steps == {"can": 8, "box": 8}
    assert not tally.done()


def test_a_run_criterion_needs_a_sustained_median_and_breaks_on_a_change_of_class() -> None:
    tally = CriteriaTally([1000], [0.5], [3], [2], window=4)
    # window 1: can runs of 3; window 2: 2 can, a box step between, 1 can: longest 2
    steps = [("can", 1)] * 3 + [(None, 0)] + [("can", 1), ("can", 1), ("box", 1), ("can", 1)]
    # window 3: 4 can in a row -> median of the last 2 windows (2, 4) is 3
    steps += [("can", 1)] * 4
    for t, (label, feedback) in enumerate(steps, start=1):
        tally(_step(t, label, "reward", feedback))
        if t == 8:
            assert "can" not in tally.met["runs3@2"]  # median of (3, 2) is 2.5
    assert tally.met["runs3@2"]["can"] == (10, 12)
    assert "box" not in tally.met["runs3@2"]


def test_cells_change_the_world_one_parameter_at_a_time() -> None:
    assert parse_cell("default") == {}
    assert parse_cell("can_radius_cm=2.2+box_tilt_deg=0") == {
        "can_radius_cm": 2.2,
        "box_tilt_deg": 0.0,
    }
    for bad in ("can_radius=2", "noise_cm", "noise_cm=loud"):
        with pytest.raises(ValueError):
            parse_cell(bad)
    default = world_of("default")
    assert default.sonar == PusherWorld().sonar and default.geometry == PusherWorld().geometry
    world = world_of("can_radius_cm=2.2+box_tilt_deg=0+oblique_noise_cm=2+slip_scale=0")
    assert world.catalogue["can"].radius == 2.2 and world.catalogue["box"].max_tilt_deg == 0
    assert world.sonar.oblique_noise_cm == 2.0 and world.slip.sd == 0.0
    assert default.catalogue["can"].radius == 3.3  # the catalogue itself is untouched
    world.reset(seed=0, options={"object": "box"})
    assert world.step(0)[2]["object_pose"][2] == 0.0  # put down square


def test_a_run_may_stop_early() -> None:
    figures = train_pusher(500, 0, window=100, stop=lambda: True)
    assert figures["steps"] == 1 and len(figures["windows"]) == 1


def test_the_quick_study_gives_a_ratio_per_seed(quick: Run, tmp_path: Path) -> None:
    res = quick("sensitivity")
    s = res["summary"]
    assert [c["cell"] for c in s["cells"]] == list(res["settings"]["cells"])
    key = "runs3@2"
    runs = res["runs"]["default"]
    ratios = [r["met"][key]["can"][0] / r["met"][key]["box"][0] for r in runs]
    default = s["cells"][0]["criteria"][key]
    assert default["ratio"]["n"] == len(runs) == 2
    assert math.isclose(default["ratio"]["mean"], sum(ratios) / 2)
    for r in runs:  # a criterion is met once, within the steps run
        for met in r["met"].values():
            for hit in met.values():
                assert hit is None or (hit[0] <= hit[1] <= r["steps"])
    assert all(c["verify_share"]["min"] == 1.0 for c in s["cells"])
    # the seed the cells were chosen on (seed 0) is reported apart from the held-out one
    assert res["settings"]["tuned_on"] == [0]
    held, tuning = default["held_out"], default["tuning"]
    assert held["seeds"] == [1] and tuning["seeds"] == [0]
    assert held["ratio"]["mean"] == pytest.approx(ratios[1])
    assert tuning["ratio"]["mean"] == pytest.approx(ratios[0])
    assert [p.name for p in draw(res, tmp_path)] == ["sensitivity.png"]
