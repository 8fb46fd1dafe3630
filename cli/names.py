"""The names the command line offers, for ``--help`` and shell completion without importing
the model (numpy), the worlds (pymunk) or the store (SQLAlchemy).

Each is the registry's own list written out: tests/cli/test_startup.py keeps them equal to
``sct_model.events.KINDS``, ``sct_model.selection.STRATEGIES`` and ``adapters.sim.SIM_WORLDS``.
"""

from __future__ import annotations

EVENT_KINDS = ("run", "obs", "action", "reward", "object", "phase", "end")
"""The event kinds (the events contract, design.md)."""
STRATEGY_NAMES = (
    "count",
    "hierarchical",
    "mixture",
    "qlearning",
    "random",
    "sarsa",
    "schema",
    "ucb",
)
"""The action-selection strategies, sorted."""
SIM_WORLD_NAMES = ("arena", "pusher")
"""The simulated worlds, sorted."""
