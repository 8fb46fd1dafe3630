"""The agent host's view of one running agent."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from sct_model.events import ActionEvent, ObsEvent

RECENT_ACTIONS = 64
"""Actions remembered per agent, to answer a retried observation with the same action."""


@dataclass
class AgentSlot:
    """One agent's current run, as the host sees it: paused or not, its latest observation,
    and the actions it decided lately (a retry is answered from them)."""

    run: str
    agent: str
    paused: bool = False
    last_obs: ObsEvent | None = None
    recent: OrderedDict[tuple[int, int], ActionEvent] = field(default_factory=OrderedDict)
    """(episode, t) -> the action published for it."""
    seen: float = 0.0
    """When the agent last sent something (the caller's clock)."""

    def remember(self, episode: int, action: ActionEvent) -> None:
        self.recent[(episode, action.t)] = action
        while len(self.recent) > RECENT_ACTIONS:
            self.recent.popitem(last=False)
