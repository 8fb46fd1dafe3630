"""The agent in this process: a :class:`~sensorimotor.services.driver.Brain` that is the
service's own agent host (:class:`~sensorimotor.services.agent.AgentHost`), writing what it
stores to a sink (a log, or memory).

Every event goes through :meth:`AgentHost.take <sensorimotor.services.agent.AgentHost.take>`,
as on the bus, and only the events of its outcome reach ``emit``, so what it writes always
folds and is admitted by the same rules as the service's. Decisions are the host's too (the
agent's strategy within the action mask of the observation, with the generator of (run seed,
episode, t)), so ``sct replay --verify`` recomputes them. The driver asks for an action after
it has shown the step's events (so that an experiment's hook can place an object or change a
phase in between): the host holds the agent paused, so an observation waits for its action
until :meth:`InProcessBrain.decide` asks the host for it (``AgentHost.decide``). Events go in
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
from sct_model.fold import AgentState, FoldError
from sensorimotor.services.agent import AgentHost, Message
from sensorimotor.services.outcome import Outcome
from sensorimotor.services.protocol import Control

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
        self.host = AgentHost(Fold(belief=belief))
        self.run_id, self.agent_id = run.run, run.agent
        self._strategy = strategy
        self._start(self.host, run)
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
        self.emit, self.flush = emit, None
        self.run_id, self.agent_id = run, agent
        self._strategy = None
        self.state = fold.state(run, agent)
        self.state.ended = False
        self.host = AgentHost(fold)  # it holds every run of the fold that has not ended
        self._pause()
        self.t = max(self.state.t, 0)
        return self

    @property
    def fold(self) -> Fold:
        return self.host.fold

    def _start(self, host: AgentHost, event: RunEvent) -> None:
        """Start the run in ``host`` (its outcome is not written: the caller writes ``event``
        itself), with this agent's strategy object."""
        strategy = self._strategy
        started = event
        if strategy is not None and ":" not in strategy.name and strategy.name not in STRATEGIES:
            # a strategy an experiment brings along: the fold starts from the schema and takes
            # the object (a strategy named with its settings, sct_model.baselines, the fold
            # builds from the name, as a replay does)
            started = replace(event, config={**event.config, "strategy": "schema"})
        self._check(host.take(started, NOW))
        if strategy is not None and ":" not in strategy.name:
            st = host.fold.state(event.run, event.agent)  # the very object, with its settings
            st.strategy = strategy
            st.model.strategy = strategy
        if host is getattr(self, "host", None):
            self._pause()

    def _pause(self) -> None:
        """Hold the agent paused: an observation waits for :meth:`decide`."""
        self._check(self.host.take(Control(self.agent_id, "pause"), NOW))

    @staticmethod
    def _check(out: Outcome) -> list[Event]:
        """The events of an outcome; a refusal is the caller's mistake (an event out of
        order), raised as the fold would."""
        if out.refusal is not None:
            raise FoldError(out.refusal.why)
        return out.events

    @property
    def model(self) -> SMCModel:
        return self.state.model

    def _take(self, message: Message) -> None:
        for event in self._check(self.host.take(message, NOW)):
            self.emit(event)

    # -- the Brain protocol ----------------------------------------------------------------
    def observe(self, obs: ObsEvent) -> None:
        self.t = obs.t
        self._take(obs)

    def decide(self) -> Decision:
        out = self.host.decide(self.agent_id)
        if not out.actions:
            raise FoldError(f"run {self.run_id!r}: no observation waits for an action")
        action = out.actions[0]
        for event in self._check(out):
            self.emit(event)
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
                self._start(AgentHost(fold), event)
            else:
                fold.apply(event)
        return float(fold.verify_stats()["share"])


NOW = 0.0
"""The host's clock in process: constant, for nothing here parks or is abandoned."""
