"""The names the command line offers, for ``--help`` and shell completion without importing
the model (numpy), the worlds (pymunk) or the store (SQLAlchemy).

Each is the registry's own list written out: tests/cli/test_startup.py keeps them equal to
``sct_model.events.KINDS``, ``sct_model.selection.STRATEGIES`` and
``sensorimotor.adapters.sim.SIM_WORLDS``.
"""

from __future__ import annotations

EVENT_KINDS = ("run", "obs", "action", "reward", "object", "phase", "end")
"""The event kinds (the events contract, design.md)."""
STRATEGY_NAMES = (
    "active",
    "count",
    "hierarchical",
    "mixture",
    "planner",
    "qlearning",
    "random",
    "sarsa",
    "schema",
    "ucb",
)
"""The action-selection strategies, sorted."""
SIM_WORLD_NAMES = ("arena", "pusher")
"""The simulated worlds, sorted."""
EXPERIMENTS = {
    "fig3": "the arena: SMC panels, object-specific SMCs, following",
    "fig4": "the pusher: p_o^1 panels of can and box by arm state",
    "fig5": "recognition: belief per object after swaps",
    "fig6": "operant conditioning: consecutive pushes, exploration",
    "beyond": "beyond the paper: accuracy, robustness, scaling",
    "baselines": "behaviour baselines: random, Q-learning, SARSA, UCB against the schema and count",
    "recognition": (
        "recognition baselines: the reading alone, n-gram and HMM readers, p(s'|a), SMCs per h, "
        "the mixture over h"
    ),
    "twins": "look-alike objects: the SMC belief against reading-only readers (variant contingent)",
    "nullmodel": "a null model for Fig. 3c: block-permuted labels",
    "prediction": "held-out log-loss per h and a mixture",
    "sensitivity": "Fig. 6's can/box ratio under other exploitation criteria and world parameters",
    "active": "active perception: expected-entropy actions and the swap filter",
    "planning": (
        "planning on the contingencies: a planner on the SMC counts against Q-learning with arm "
        "state"
    ),
    "history": "how much history pays: recognition and held-out log-loss per h and training length",
}
"""Each experiment's one-line summary (``experiments.NAMES`` in order and each ``EXPERIMENT``'s
``summary``), for ``sct experiment --help`` without the experiments' settings."""
