"""sct_model: the sensorimotor-contingency model of Maye & Engel (ICRA 2011), pure and I/O-free.

Standard library and numpy only.  See :class:`SMCModel` for the model (section II of the
paper), :mod:`sct_model.events` for the event types and :class:`Fold` for the fold of a log.
"""

from sct_model import active as active  # registers active
from sct_model import baselines as baselines  # registers qlearning, sarsa, ucb
from sct_model import planning as planning  # registers planner
from sct_model.belief import Belief, BeliefConfig
from sct_model.events import (
    SCHEMA_VERSION,
    Event,
    EventError,
    Kind,
    event_from_dict,
    event_to_dict,
)
from sct_model.exploration import CountBasedExploration
from sct_model.fold import AgentState, Fold, FoldError, StepColumns
from sct_model.model import SMCModel
from sct_model.selection import (
    STRATEGIES,
    ContextStats,
    Decision,
    DecisionSchema,
    HierarchicalReward,
    RandomExploration,
    Strategy,
    strategy,
)

__all__ = [
    "SCHEMA_VERSION",
    "STRATEGIES",
    "AgentState",
    "Belief",
    "BeliefConfig",
    "ContextStats",
    "CountBasedExploration",
    "Decision",
    "DecisionSchema",
    "Event",
    "EventError",
    "Fold",
    "FoldError",
    "HierarchicalReward",
    "Kind",
    "RandomExploration",
    "SMCModel",
    "StepColumns",
    "Strategy",
    "event_from_dict",
    "event_to_dict",
    "strategy",
]
