"""Simulated worlds in pymunk (Maye & Engel, ICRA 2011, section III).

* :class:`~sensorimotor.adapters.sim.arena.ArenaWorld`: the agent in the arena with a pole and a
  wall (III-A).
* :class:`~sensorimotor.adapters.sim.pusher.PusherWorld`: the LEGO pusher robot and its objects
  (III-B).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.world import World

__all__ = ["SIM_WORLDS", "ArenaWorld", "PusherWorld", "make_sim_world"]

SIM_WORLDS: dict[str, Callable[..., World]] = {"arena": ArenaWorld, "pusher": PusherWorld}
"""The simulated worlds by name."""


def make_sim_world(name: str, **settings: Any) -> World:
    """Build the simulated world called ``name`` ("arena" or "pusher") with ``settings``."""
    try:
        factory = SIM_WORLDS[name]
    except KeyError:
        raise ValueError(f"unknown world {name!r}; known: {sorted(SIM_WORLDS)}") from None
    return factory(**settings)
