"""The arena of section III-A: a binary pole, a graded wall, a pole moving CCW, rewards."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sensorimotor.adapters.sim.arena import ArenaGeometry, ArenaWorld

POLE_READING = 4


def sweep(
    world: ArenaWorld, centre: float, half_width_deg: float, step_deg: float = 0.25
) -> list[tuple[float, int, str | None]]:
    """(angle offset in degrees, reading, label) along headings around ``centre``."""
    offsets = np.arange(-half_width_deg, half_width_deg + step_deg / 2, step_deg)
    return [(float(d), *world.probe(centre + math.radians(d))[:2]) for d in offsets]


def test_pole_reading_appears_only_within_its_angular_range() -> None:
    world = ArenaWorld()
    world.reset(seed=0, options={"pole_angle": -math.pi})
    readings = sweep(world, -math.pi, 30.0)
    on_pole = [d for d, reading, label in readings if label == "pole"]
    assert on_pole, "the pole must be seen when faced"
    assert all(reading == POLE_READING for _, reading, label in readings if label == "pole")
    width = max(on_pole) - min(on_pole)
    assert 8.0 <= width <= 11.0
    assert all(abs(d) <= 5.5 for d in on_pole)
    assert all(reading == 0 for d, reading, _ in readings if abs(d) > 6.0)


def test_wall_reading_is_graded_over_about_forty_degrees() -> None:
    geo = ArenaGeometry()
    world = ArenaWorld(geometry=geo)
    world.reset(seed=0)
    centre = math.radians(geo.wall_center_deg)
    readings = [(d, r) for d, r, label in sweep(world, centre, 30.0) if label == "wall"]
    seen = [d for d, _ in readings]
    assert 35.0 <= max(seen) - min(seen) <= 45.0
    values = [r for _, r in readings]
    assert set(values) == {1, 2, 3, 4}
    # the slanted wall gets farther counter-clockwise: readings never rise along the sweep
    assert all(a >= b for a, b in itertools.pairwise(values))


def test_pole_in_front_of_the_wall_reads_like_the_wall() -> None:
    geo = ArenaGeometry()
    world = ArenaWorld(geometry=geo)
    near_end = math.radians(geo.wall_center_deg - geo.wall_width_deg / 2 + 2.0)
    world.reset(seed=0, options={"pole_angle": -math.pi})
    wall_reading, wall_label, _ = world.probe(near_end)
    world.reset(seed=0, options={"pole_angle": near_end})
    pole_reading, pole_label, _ = world.probe(near_end)
    assert (wall_label, pole_label) == ("wall", "pole")
    assert pole_reading == wall_reading


def test_pole_moves_counter_clockwise_and_is_seen_where_it_moved() -> None:
    world = ArenaWorld(pole_speed_deg=2.0, turn_noise_deg=0.0)
    start = -math.pi
    world.reset(seed=0, options={"pole_angle": start, "heading": 0.0})
    for _ in range(30):
        world.step(0)
        world.step(2)  # little left, little right: the heading stays put
    _, _, info = world.step(0)
    moved = math.remainder(info["pole_angle"] - start, math.tau)
    assert moved == pytest.approx(math.radians(2.0 * 61))
    assert world.probe(info["pole_angle"])[1] == "pole"
    assert world.probe(start)[1] is None


@pytest.mark.parametrize(("action", "turn_deg"), [(0, 5.0), (1, 15.0), (2, -5.0), (3, -15.0)])
def test_turns_without_noise_are_exact(action: int, turn_deg: float) -> None:
    world = ArenaWorld(turn_noise_deg=0.0)
    world.reset(seed=0, options={"heading": 0.0})
    _, _, info = world.step(action)
    assert info["heading"] == pytest.approx(math.radians(turn_deg))


def test_turn_noise_spreads_the_turns() -> None:
    world = ArenaWorld(turn_noise_deg=1.0)
    world.reset(seed=5, options={"heading": 0.0})
    turns = []
    heading = 0.0
    for _ in range(400):
        _, _, info = world.step(1)
        turns.append(math.degrees(math.remainder(info["heading"] - heading, math.tau)))
        heading = info["heading"]
    assert np.mean(turns) == pytest.approx(15.0, abs=0.2)
    assert 0.8 < np.std(turns) < 1.2


@pytest.mark.parametrize("rewarded", ["pole", "wall", None])
def test_observer_rewards_facing_the_rewarded_object(rewarded: str | None) -> None:
    world = ArenaWorld(rewarded=rewarded)
    world.reset(seed=2)
    rewarded_steps = 0
    for action in np.random.default_rng(2).integers(0, 4, size=600):
        _, feedback, info = world.step(int(action))
        assert feedback == (1 if rewarded is not None and info["object"] == rewarded else 0)
        rewarded_steps += feedback
    assert (rewarded_steps > 0) == (rewarded is not None)


def test_info_reports_heading_object_and_raw_distance() -> None:
    world = ArenaWorld()
    obs, info = world.reset(seed=0, options={"heading": -math.pi, "pole_angle": -math.pi})
    assert obs == POLE_READING
    assert info["object"] == "pole"
    assert info["heading"] == pytest.approx(math.pi)
    assert 40.0 < info["raw"][0] <= 50.0
    obs, info = world.reset(seed=0, options={"heading": 0.0})
    assert (obs, info["object"], info["raw"]) == (0, None, [math.inf])


def test_bad_settings_raise() -> None:
    with pytest.raises(ValueError, match="rewarded"):
        ArenaWorld(rewarded="chair")
    with pytest.raises(ValueError, match="turn_noise"):
        ArenaWorld(turn_noise_deg=-1.0)
    with pytest.raises(ValueError, match="options"):
        ArenaWorld().reset(options={"colour": 1})
