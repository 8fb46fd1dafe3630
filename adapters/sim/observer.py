"""The simulated observer of the pusher: see :mod:`sensorimotor.adapters.pusher_task`, where it
lives.

Kept so that ``from sensorimotor.adapters.sim.observer import PusherObserver`` goes on working;
the rules belong to the task (shared with the EV3 robot), not to the simulator.
"""

from __future__ import annotations

from sensorimotor.adapters.pusher_task import DEFAULT_RULES, PusherObserver, PushRule, Side

__all__ = ["DEFAULT_RULES", "PushRule", "PusherObserver", "Side"]
