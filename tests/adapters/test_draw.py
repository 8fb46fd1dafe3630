"""The picture of the worlds: what is drawn where, from the world's own state."""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.draw import Caption, draw_world, rgb_array
from sensorimotor.adapters.sim.pusher import PusherWorld

ARM_DOWN = (20, 30, 60)
REWARD = (30, 160, 60)
PENALTY = (210, 40, 40)
BOX = (150, 100, 40)


def count(frame: np.ndarray, colour: tuple[int, int, int]) -> int:
    return int(np.all(frame == colour, axis=-1).sum())


def test_pusher_arms_object_and_feedback_are_drawn() -> None:
    world = PusherWorld()
    _, info = world.reset(seed=0, options={"object": "box"})
    up = rgb_array(draw_world(world, info))
    assert count(up, BOX) > 200 and count(up, ARM_DOWN) == 0  # a box, both arms up
    assert count(up, REWARD) == 0 and count(up, PENALTY) == 0
    _, feedback, info = world.step(7)  # lower the right arm: rewarded for a box (III-B-3)
    assert feedback == 1
    down = rgb_array(draw_world(world, info, Caption(1, "right arm down", "explore", feedback)))
    assert count(down, ARM_DOWN) > 20
    assert count(down, REWARD) > 1000  # the green border and its label
    penalised = rgb_array(draw_world(world, info, Caption(2, "x", None, -1)))
    assert count(penalised, PENALTY) > 1000 and count(penalised, REWARD) == 0


def test_a_world_with_a_box_of_its_own_draws_that_box() -> None:
    from dataclasses import replace

    from sensorimotor.adapters.sim.objects import OBJECT_CATALOGUE

    wide = ((-8.0, -2.5), (8.0, -2.5), (8.0, 2.5), (-8.0, 2.5))  # 16 cm instead of 8
    world = PusherWorld(objects={"box": replace(OBJECT_CATALOGUE["box"], vertices=wide)})
    _, info = world.reset(seed=0, options={"object": "box"})
    plain = PusherWorld()
    _, plain_info = plain.reset(seed=0, options={"object": "box"})
    big = count(rgb_array(draw_world(world, info)), BOX)
    assert big > 1.7 * count(rgb_array(draw_world(plain, plain_info)), BOX)


def test_pusher_beam_reaches_the_object_or_goes_on() -> None:
    world = PusherWorld()
    _, info = world.reset(seed=0, options={"object": "can"})
    beam = (240, 140, 20)
    assert count(rgb_array(draw_world(world, info)), beam) > 20
    _, info = world.reset(seed=0, options={"object": None})  # empty table: no echo
    empty = rgb_array(draw_world(world, info))
    assert count(empty, beam) == 0 and count(empty, (245, 200, 150)) > 100


def test_arena_draws_the_ray_and_the_pole() -> None:
    world = ArenaWorld()
    _, info = world.reset(seed=0, options={"heading": -3.1})  # looking at the pole
    assert info["object"] == "pole"
    frame = rgb_array(draw_world(world, info, Caption(0, None, None, 1)))
    assert frame.shape == (240, 320, 3)
    assert count(frame, (240, 140, 20)) > 10 and count(frame, (60, 60, 60)) > 5


def test_unknown_world_and_tiny_size_are_refused() -> None:
    class Other:
        name = "other"

    with pytest.raises(ValueError, match="no picture for the world 'other'"):
        draw_world(Other(), {})  # type: ignore[arg-type]
    from sensorimotor.adapters.sim.draw import draw_pusher

    world = PusherWorld()
    _, info = world.reset(seed=0)
    with pytest.raises(ValueError, match="allowed: at least 160x120"):
        draw_pusher(world, info, size=(10, 10))
