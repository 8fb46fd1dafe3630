"""The paper's words for actions and sensor values, from the world named in the run event.

A run event names its world (``pusher``, ``arena``, ...).  The simulated worlds carry their labels
(:data:`sensorimotor.adapters.sim.pusher.PUSHER_ACTIONS` with footnote 1's
:data:`sensorimotor.adapters.profile.PROFILE_LABELS`; the arena's turns and distance bins).  A run
whose ``config`` has ``action_labels`` / ``sensor_labels`` lists (a log brought in from another
robot) uses those.  Anything else, or labels whose number does not match ``n_actions`` /
``n_sensors``, falls back to the numbers themselves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Labels:
    """Names of actions ``0..n_actions-1`` and of sensor values ``0..n_sensors-1``."""

    actions: tuple[str, ...] = ()
    sensors: tuple[str, ...] = ()

    def action(self, a: int | None) -> str:
        if a is None:
            return ""
        return self.actions[a] if 0 <= a < len(self.actions) else str(a)

    def sensor(self, s: int | None) -> str:
        if s is None:
            return ""
        return self.sensors[s] if 0 <= s < len(self.sensors) else str(s)


NUMBERS = Labels()
"""No labels: actions and sensor values show as numbers."""


def _world_labels(world: str) -> tuple[Sequence[str], Sequence[str]] | None:
    from sensorimotor.adapters.sim import SIM_WORLDS

    factory = SIM_WORLDS.get(world)
    if factory is None:
        return None
    actions = getattr(factory, "action_labels", None)
    sensors = getattr(factory, "sensor_labels", None)
    if not isinstance(actions, tuple) or not isinstance(sensors, tuple):
        return None
    return actions, sensors


def _fits(names: object, n: int | None) -> tuple[str, ...] | None:
    """``names`` as a tuple if it is a list of ``n`` strings (any number when ``n`` is None)."""
    if not isinstance(names, list | tuple) or not all(isinstance(x, str) for x in names):
        return None
    return tuple(names) if n is None or len(names) == n else None


def labels_for(
    world: str | None,
    n_actions: int | None,
    n_sensors: int | None,
    config: Mapping[str, Any] | None = None,
) -> Labels:
    """The labels of a run (see the module docstring); ``n_actions`` / ``n_sensors`` None
    (a state reply, which does not carry them): the world's labels as they are."""
    config = config or {}
    actions: tuple[str, ...] | None = _fits(config.get("action_labels"), n_actions)
    sensors: tuple[str, ...] | None = _fits(config.get("sensor_labels"), n_sensors)
    known = _world_labels(world) if world else None
    if known is not None:
        actions = actions or _fits(known[0], n_actions)
        sensors = sensors or _fits(known[1], n_sensors)
    return Labels(actions or (), sensors or ())
