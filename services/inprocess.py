"""The agent in this process: a :class:`~services.driver.Brain` whose model is the fold of the
events it writes to a sink (a log, or memory).

Every event is applied to a :class:`~sct_model.Fold` first and handed to ``emit`` only if the
fold takes it, so what it writes always folds. Decisions come from
:meth:`~sct_model.Fold.act`, as the service's: the agent's strategy within the action mask of
the observation, with the generator of (run seed, episode, t), so ``sct replay --verify``
recomputes them and ``sct replay`` folds the log into the very model that decided. Events go in
the order the service writes them: obs(t), action(t), reward(t), obs(t+1), ...
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace

from sct_model import STRATEGIES, BeliefConfig, Decision, Fold, SMCModel, Strategy
from sct_model.events import (
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sct_model.fold import AgentState

__all__ = ["Emit", "InProcessBrain"]

Emit = Callable[[Event], object]
"""Where each event the fold took goes (``EventLog.add``, a list's ``append``, ...)."""


class InProcessBrain:
    """The agent of run ``run``, hosted here, writing its events to ``emit``.

    ``strategy``, when given, is the very object that decides, and its name goes into the
    run's config. A strategy whose name is not in :data:`sct_model.STRATEGIES` (one an
    experiment brings along) is logged under its name, but the fold here starts from the
    schema and then takes the object: a fold elsewhere (``sct replay``) needs the name
    registered. ``belief``: the model's belief setting (None: no belief). ``flush``, if
    given, is called when the run ends (a log that batches: ``EventLog.flush``).
    """

    def __init__(
        self,
        emit: Emit,
        run: RunEvent,
        *,
        strategy: Strategy | None = None,
        belief: BeliefConfig | None = BeliefConfig(),  # noqa: B008 - frozen, immutable
        flush: Callable[[], object] | None = None,
    ) -> None:
        if strategy is not None:
            run = replace(run, config={**run.config, "strategy": strategy.name})
        self.emit, self.flush = emit, flush
        self.fold = Fold(belief=belief)
        self.run_id, self.agent_id = run.run, run.agent
        self._strategy = strategy
        self._start_fold(self.fold, run)
        emit(run)
        self.state: AgentState = self.fold.state(run.run, run.agent)
        self.t = -1

    @classmethod
    def resume(cls, emit: Emit, fold: Fold, run: str, agent: str) -> InProcessBrain:
        """The agent that goes on with run ``run`` of ``agent`` in ``fold`` (which it takes
        over: give it a copy, ``other.copy()``), writing its further events
        to ``emit``; a run that has ended is reopened in that fold, so a test after a run (the
        demo's recognition test) decides and learns as the run's agent would."""
        self = cls.__new__(cls)
        self.emit, self.fold = emit, fold
        self.flush = None
        self.run_id, self.agent_id = run, agent
        self._strategy = None
        self.state = fold.state(run, agent)
        self.state.ended = False
        self.t = max(self.state.t, 0)
        return self

    def _start_fold(self, fold: Fold, event: RunEvent) -> None:
        """Apply the run event to ``fold``, with this agent's strategy object."""
        strategy = self._strategy
        if strategy is not None and ":" in strategy.name:
            # named with its settings (sct_model.baselines): the fold builds its own from the
            # name, as a replay does (a learning strategy's table is the fold's, not shared)
            fold.apply(event)
            return
        if strategy is not None and strategy.name not in STRATEGIES:
            fold.apply(replace(event, config={**event.config, "strategy": "schema"}))
        else:
            fold.apply(event)
        if strategy is not None:  # the very object given, with whatever settings it has
            st = fold.state(event.run, event.agent)
            st.strategy = strategy
            st.model.strategy = strategy

    @property
    def model(self) -> SMCModel:
        return self.state.model

    def _take(self, event: Event) -> None:
        if self.fold.apply(event):  # what the fold takes, and only that, is written
            self.emit(event)

    # -- the Brain protocol ----------------------------------------------------------------
    def observe(self, obs: ObsEvent) -> None:
        self.t = obs.t
        self._take(obs)

    def decide(self) -> Decision:
        action = self.fold.act(self.run_id, self.agent_id)
        self.emit(action)
        return Decision(action.a, action.mode)

    def reward(self, t: int, value: int) -> None:
        self._take(RewardEvent(run=self.run_id, agent=self.agent_id, t=t, value=value))

    def place(self, t: int, label: str) -> None:
        self._take(ObjectEvent(run=self.run_id, agent=self.agent_id, t=t, label=label))

    # -- what an experimenter does beside the loop -----------------------------------------
    def set_object(self, label: str | None) -> None:
        """An object event at the current t (None: the object in front is unknown)."""
        self._take(ObjectEvent(run=self.run_id, agent=self.agent_id, t=max(self.t, 0), label=label))

    def phase(self, phase: str | None = None, strategy: str | None = None) -> None:
        """A phase and/or strategy change at the current t."""
        self._take(
            PhaseEvent(
                run=self.run_id,
                agent=self.agent_id,
                t=max(self.t, 0),
                phase=phase,
                strategy=strategy,
            )
        )

    def end(self) -> None:
        """The run ends; the sink is flushed."""
        self._take(EndEvent(run=self.run_id, agent=self.agent_id))
        if self.flush is not None:
            self.flush()

    def verify_share(self, events: Iterable[Event]) -> float:
        """Refold this run's events of ``events`` with decision checking; the share of the
        decisions recomputed alike."""
        fold = Fold(belief=None, verify=True)
        for event in events:
            if event.run != self.run_id:
                continue
            if isinstance(event, RunEvent):
                self._start_fold(fold, event)
            else:
                fold.apply(event)
        return float(fold.verify_stats()["share"])
