"""The world contract (adapters.world) checked over every simulated world."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest

from sensorimotor.adapters.sim import make_sim_world
from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.world import World, WorldCheckError, check_action, check_world

WORLDS: dict[str, Callable[[], World]] = {
    "arena": lambda: ArenaWorld(pole_speed_deg=1.0),
    "pusher": PusherWorld,
    "pusher-5-classes": lambda: PusherWorld(
        classes=("can", "box", "triangle", "small can", "large can")
    ),
}


@pytest.fixture(params=sorted(WORLDS))
def world(request: pytest.FixtureRequest) -> World:
    return WORLDS[request.param]()


def test_check_world_passes(world: World) -> None:
    assert isinstance(world, World)
    check_world(world, seed=3, steps=150)


def test_same_seed_same_run_different_seed_other_run(world: World) -> None:
    def run(seed: int) -> list[tuple[int, int, list[float]]]:
        world.reset(seed=seed)
        actions = np.random.default_rng(0).integers(0, world.n_actions, size=80)
        return [(o, f, i["raw"]) for o, f, i in (world.step(int(a)) for a in actions)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_step_before_reset_raises(world: World) -> None:
    with pytest.raises(RuntimeError, match="before reset"):
        world.step(0)


@pytest.mark.parametrize("bad", [-1, 99, 2.0, "1", None, True])
def test_bad_action_raises_value_error_naming_it(world: World, bad: object) -> None:
    world.reset(seed=0)
    expected = rf"action {re.escape(repr(bad))}.*expected an int in 0\.\.{world.n_actions - 1}"
    with pytest.raises(ValueError, match=expected):
        world.step(bad)  # type: ignore[arg-type]


def test_numpy_integer_actions_are_accepted() -> None:
    assert check_action(np.int64(3), 4) == 3
    assert type(check_action(np.int8(0), 4)) is int


def test_check_world_catches_a_broken_world() -> None:
    class Leaky(ArenaWorld):
        """Draws from a generator that reset does not reseed: not deterministic."""

        _leak = np.random.default_rng()

        def step(self, action: int) -> tuple[int, int, dict[str, object]]:
            obs, feedback, info = super().step(action)
            info["raw"] = [float(self._leak.random())]
            return obs, feedback, info

    with pytest.raises(WorldCheckError, match="same seed"):
        check_world(Leaky(), steps=20)


def test_close_twice_and_reset_reopens(world: World) -> None:
    world.reset(seed=1)
    world.close()
    world.close()
    with pytest.raises(RuntimeError):
        world.step(0)
    obs, _ = world.reset(seed=1)
    assert 0 <= obs < world.n_sensors
    world.step(0)


def test_make_sim_world_by_name() -> None:
    assert isinstance(make_sim_world("arena", pole_speed_deg=2.0), ArenaWorld)
    assert make_sim_world("pusher", classes=("box",)).name == "pusher"
    with pytest.raises(ValueError, match="unknown world"):
        make_sim_world("kitchen")
