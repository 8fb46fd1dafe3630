"""Where idle agents wait out of memory: a snapshot of the one agent, and the log.

The service parks an agent that sent nothing for ``Limits.idle_after_s``: its state is
written as a snapshot of that agent's scope (:mod:`sensorimotor.store.snapshots`, at the log's
last seq) and leaves memory.  Its next message brings it back: a replay of that run and agent
starts from the snapshot and folds what the log holds after it, so the state is exactly what it
was (the log stays the truth; a lost snapshot only makes the return slower).
"""

from __future__ import annotations

from typing import Protocol

from sct_model.fold import AgentState, Fold
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import prune_snapshots, save_snapshot, scope_of


class Parking(Protocol):
    """What the service needs to let agents leave memory and come back."""

    def park(self, fold: Fold, state: AgentState, seq: int) -> None:
        """Keep ``state`` (of ``fold``'s kind: history lengths, belief) as of ``seq``."""

    def fetch(self, fold: Fold, run: str, agent: str) -> AgentState | None:
        """The agent's state (for ``fold``'s kind) from what was kept and the log; None if
        the log has no such run."""


class LogParking:
    """:class:`Parking` in the log's own database (see the module docstring)."""

    def __init__(self, log: SqlLog) -> None:
        self.log = log

    def park(self, fold: Fold, state: AgentState, seq: int) -> None:
        one = Fold(fold.histories, fold.belief)
        one.agents[(state.run.run, state.run.agent)] = state
        save_snapshot(self.log, one, seq, scope=scope_of(state.run.run, state.run.agent))
        prune_snapshots(self.log, keep=2)

    def fetch(self, fold: Fold, run: str, agent: str) -> AgentState | None:
        result = replay(
            self.log,
            histories=fold.histories,
            belief=fold.belief,
            run=run,
            agent=agent,
            progress=False,
        )
        return result.fold.agents.get((run, agent))
