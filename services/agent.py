"""The agent host: what the SMC service decides for each message, with no I/O at all.

``AgentHost.take(message, now)`` takes one message (a decoded event or control message;
``receive(key_expr, payload, now)`` decodes bytes off the bus first) and returns an
:class:`~sensorimotor.services.outcome.Outcome`: the events to store (in one transaction, in
order), the actions to publish once they are stored, and the refusal with its reason where
the message is not taken.  It opens no socket or database, starts no thread and reads no
clock: ``now`` is the caller's (monotonic seconds).  Admission, episodes, duplicates, late
answers (a retried observation gets the action already decided), parking and the limits on
agents live here and nowhere else; the fold (``sct_model.fold.Fold``) is the rule of the log.

In process, with a sink that stores events (a log or a list)::

    host = AgentHost()
    host.take(run_event, now)                 # .events == [run_event]
    out = host.take(obs_event, now)           # .events == [obs_event, action]
    sink.append(out.events)                   # store first, then act
    action = out.actions[0]

The zenoh service (services/service.py) is the other shell: decode, take, commit, publish.
Where the host lacks an agent's state (a parked agent; on a shard, an agent it does not
hold) ``Outcome.needs`` says so and nothing is done: the caller fetches it and calls
:meth:`AgentHost.take_with` (hand it over, take the message again).  An in-process caller
that never parks (``parks=False``) and is no shard never gets a need.  A shard claims an
agent only for a message that decodes and is admitted as far as the host can tell without
its state, holds at most ``limits.max_live_agents`` agents, and lets go
(``Outcome.released``) of those it only looked at, of parked ones and of idle ones with no
running run.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable, Mapping
from typing import Any

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    EventError,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sct_model.fold import AgentState, Fold, FoldError, check_run
from sct_model.selection import STRATEGIES
from sensorimotor.services import protocol
from sensorimotor.services.gone import UNKNOWN, GoneRuns, digest
from sensorimotor.services.limits import DEFAULT_LIMITS, Buckets, Limits
from sensorimotor.services.outcome import Need, Outcome
from sensorimotor.services.slots import AgentSlot
from sensorimotor.services.stats import HostStats

Message = Event | protocol.Control
MAX_UNSTORABLE = 1024
"""Events the store refused that the host remembers, to refuse them up front."""


def decode(key_expr: str, payload: bytes, limits: Limits = DEFAULT_LIMITS) -> Message:
    """The message on ``sct/<agent>/<topic>``, checked against ``limits`` while it is
    decoded; :class:`~sensorimotor.services.protocol.ProtocolError` with its reason."""
    agent, topic = protocol.split_key(key_expr)
    if topic == "control":
        return protocol.decode_control(payload, agent, limits)
    return protocol.decode_event(payload, agent, topic, limits)


class Refused(ValueError):
    """A message that is well-formed but not taken now, with the reason it is counted by."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class AgentHost:
    """Folds, admits and decides for any number of agents (see the module docstring).

    ``parks``: idle agents leave memory (``Outcome.parked``, kept by the caller); ``shard``:
    the host holds only the agents it claimed (``Outcome.needs`` asks for a claim);
    ``forgets``: a run that ends or that a new run of its agent replaces leaves the fold
    (services/gone.py keeps a few bytes of it; its state is the log's)."""

    def __init__(
        self,
        fold: Fold | None = None,
        limits: Limits = DEFAULT_LIMITS,
        *,
        now: float = 0.0,
        parks: bool = False,
        shard: bool = False,
        forgets: bool = False,
        stats: HostStats | None = None,
    ) -> None:
        self.fold = fold if fold is not None else Fold()
        self.limits = limits
        self.parks = parks and limits.idle_after_s > 0
        self.shard = shard
        self.forgets = forgets
        self.stats = stats if stats is not None else HostStats()
        self.slots: dict[str, AgentSlot] = {}
        """The running run of each agent in memory."""
        self.away: dict[str, tuple[str, float]] = {}
        """(Not on a shard.) Parked agents: agent -> (run, when last seen)."""
        self.held: OrderedDict[str, float] = OrderedDict()
        """(Shard.) Agents this shard holds -> when last heard of, least recent first."""
        self._peer: str | None = None
        self.refused_by_store: OrderedDict[str, None] = OrderedDict()
        """Events the store refused (as their repr), refused when they come again (the
        latest :data:`MAX_UNSTORABLE`)."""
        self.run_rate = Buckets(limits.runs_per_key_s, limits.runs_burst)
        """New runs per agent key."""
        self.peer_rate = Buckets(limits.runs_per_peer_s, limits.peer_runs_burst)
        """New runs per bus peer (where the caller names the peer)."""
        self.memory_full = False
        """Set by the caller while the process holds more than ``limits.max_memory``: new
        runs are refused (reason ``memory``); running ones go on."""
        self.gone = GoneRuns()
        """Runs that left the fold: ended or replaced (``forgets``), or ended while parked."""
        for (run, agent), pos in self.fold.positions():  # a restart continues every run
            if not pos.ended:
                self.slots[agent] = AgentSlot(run, agent, seen=now)
        if forgets:  # what no slot holds is in the log only
            for (run, agent), pos in list(self.fold.positions()):
                slot = self.slots.get(agent)
                if slot is None or slot.run != run:
                    self._forget(run, agent, ended=pos.ended)

    # -- messages -------------------------------------------------------------------------
    def receive(self, key_expr: str, payload: bytes, now: float) -> Outcome:
        """Decode a message off the bus (checked against ``limits``) and take it."""
        try:
            message = decode(key_expr, payload, self.limits)
        except protocol.ProtocolError as exc:
            self.stats.rejected += 1
            return Outcome().refuse(exc.reason, str(exc))
        return self.take(message, now)

    def take(self, message: Message, now: float, peer: str | None = None) -> Outcome:
        """Take one message (from ``peer``, where the bus names it): see
        :class:`~sensorimotor.services.outcome.Outcome`."""
        out = Outcome()
        try:
            self._peer = peer
            self._take(message, now, out)
        except Refused as exc:
            out.refuse(exc.reason, str(exc))
        except (FoldError, EventError) as exc:
            out.refuse("bad-event", str(exc))
        except Exception as exc:  # the host's own code failed on this message: drop it
            out.refuse("internal", f"{type(exc).__name__}: {exc}", internal=True)
        if out.refusal is not None:
            self.stats.rejected += 1
        return out

    def take_with(
        self,
        need: Need,
        states: Mapping[tuple[str, str], AgentState],
        message: Message,
        now: float,
        peer: str | None = None,
    ) -> Outcome:
        """Hand over what ``need`` asked for (:meth:`adopt`) and take ``message`` again; on a
        shard, an agent claimed only to look at it is let go unless it runs here now."""
        self.adopt(need, states, now)
        out = self.take(message, now, peer)
        if need.room is not None and need.room in self.held and need.room not in self.slots:
            out.released.append(need.room)
            self.let_go(need.room)
        if self.shard and need.run is None:
            if need.agent in self.slots:
                self.stats.taken += 1
            else:
                out.released.append(need.agent)
                self.let_go(need.agent)
        return out

    def decide(self, agent: str) -> Outcome:
        """The action for the observation of ``agent`` that waits for one (a paused agent's:
        an in-process shell that asks for each action itself, services/inprocess.py); no
        action where none waits."""
        out = Outcome()
        slot = self.slots.get(agent)
        if slot is None:
            return out.refuse("no-run", f"agent {agent!r} has no running run here")
        st = self._position(slot)
        if st.t >= 0 and not st.decided:
            self._decide(slot, out)
        return out

    def _take(self, message: Message, now: float, out: Outcome) -> None:
        if self.refused_by_store and repr(message) in self.refused_by_store:
            raise Refused("unstorable", f"{message!r} was refused by the store before")
        need = self._need(message, out)
        if need is not None:
            out.needs = need
            return
        if self.shard:
            self.held[message.agent] = now
            self.held.move_to_end(message.agent)
        if isinstance(message, protocol.Control):
            self._control(message, now, out)
        elif isinstance(message, RunEvent):
            self._run(message, now, out)
        else:
            self._event(message, now, out)

    def _need(self, message: Message, out: Outcome) -> Need | None:
        agent = message.agent
        if self.shard:
            if agent in self.held:
                return None
            if isinstance(message, RunEvent):
                check_run(message)  # admitted as far as it can be without the agent's state
            return Need(agent, room=self._room(agent))
        away = self.away.get(agent)
        if away is None:
            return None
        if isinstance(message, protocol.Control) or away[0] == message.run:
            return Need(agent, away[0])
        return None

    def _room(self, agent: str) -> str | None:
        """(Shard.) Room for one more claim: where the shard holds its bound, the least
        recently heard of agent with no running run, to let go of once the claim is granted
        (so a claim that fails lets go of nothing); refused where every held agent runs."""
        if len(self.held) < self.limits.max_live_agents:
            return None
        idle = next((a for a in self.held if a not in self.slots), None)
        if idle is None:
            raise Refused(
                "too-many-agents",
                f"agent {agent!r}: this shard already holds {len(self.held)} agents with "
                f"running runs; allowed: at most {self.limits.max_live_agents} (end a run, "
                "or start another shard)",
            )
        return idle

    def _run(self, event: RunEvent, now: float, out: Outcome) -> None:
        gone = self.gone.get(event.run, event.agent)
        if gone is not None:  # as the fold would: the same announcement again, or refused
            if gone.digest not in (UNKNOWN, digest(event)):
                raise FoldError(
                    f"run {event.run!r} of agent {event.agent!r} has already started "
                    "(with other settings)"
                )
            self.stats.duplicates += 1
            return
        if not self.fold.knows(event.run, event.agent):
            parked = self.away.pop(event.agent, None)  # a new run: a parked one stays in the log
            if parked is not None and self.forgets:
                self.gone.add(parked[0], event.agent, UNKNOWN, ended=False)
            if event.agent not in self.slots and len(self.slots) >= self.limits.max_live_agents:
                raise Refused(
                    "too-many-agents",
                    f"run {event.run!r} of agent {event.agent!r}: this service already runs "
                    f"{len(self.slots)} agents; allowed: at most {self.limits.max_live_agents} "
                    "(end a run, or start another service)",
                )
            self._admit_new_run(event, now)
        # the fold refuses a run whose strategy or model cannot be, or another run event for
        # a stream that has one; the same one again is a retried announcement
        replaced = self.slots.get(event.agent)
        if not self.fold.apply(event):
            self.stats.duplicates += 1
            return
        out.events.append(event)
        if self.forgets and replaced is not None and replaced.run != event.run:
            self._forget(replaced.run, replaced.agent, ended=False)
        self.slots[event.agent] = AgentSlot(event.run, event.agent, seen=now)

    def _admit_new_run(self, event: RunEvent, now: float) -> None:
        """The service's budget for new runs: memory, and the rates per key and per peer."""
        who = f"run {event.run!r} of agent {event.agent!r}"
        if self.memory_full:
            raise Refused(
                "memory",
                f"{who}: the service holds its memory budget of {self.limits.max_memory} bytes "
                "(running runs go on; a new one is taken once runs end or agents leave memory)",
            )
        if not self.run_rate.take(event.agent, now):
            raise Refused(
                "run-rate",
                f"{who}: agent {event.agent!r} starts runs faster than allowed: "
                f"{self.limits.runs_per_key_s:g} a second (bursts of {self.limits.runs_burst})",
            )
        if self._peer is not None and not self.peer_rate.take(self._peer, now):
            raise Refused(
                "run-rate",
                f"{who}: this peer starts runs faster than allowed: "
                f"{self.limits.runs_per_peer_s:g} a second "
                f"(bursts of {self.limits.peer_runs_burst})",
            )

    def _forget(self, run: str, agent: str, *, ended: bool) -> None:
        """(``forgets``.)  The run leaves the fold; a few bytes of it stay (services/gone.py)."""
        code = UNKNOWN
        if self.fold.knows(run, agent):
            self.gone.remember(run, agent, self.fold.summary_of(run, agent))
            code = digest(self.fold.detach(run, agent).run)
        self.gone.add(run, agent, code, ended=ended)

    def _event(self, event: Event, now: float, out: Outcome) -> None:
        slot = self.slots.get(event.agent)
        if isinstance(event, EndEvent) and (slot is None or slot.run != event.run):
            gone = self.gone.get(event.run, event.agent)
            if (gone is not None and gone.ended) or (
                self.fold.knows(event.run, event.agent)
                and self.fold.position(event.run, event.agent).ended
            ):
                self.stats.duplicates += 1  # a repeated end of a run that has ended
                return
        if slot is None or slot.run != event.run:
            raise Refused(
                "no-run",
                f"{event.kind} event for run {event.run!r} of agent "
                f"{event.agent!r}, which has no running run here",
            )
        slot.seen = now
        if isinstance(event, ObsEvent):
            self._obs(slot, event, out)
        elif isinstance(event, RewardEvent) and event.t > self._position(slot).t:
            # a reward names a step whose action is decided; a later one is a stray retry
            # from an episode that has ended
            raise FoldError(f"reward for step {event.t}, which has no action yet")
        elif isinstance(event, RewardEvent | ObjectEvent | EndEvent | PhaseEvent):
            if self.fold.apply(event):  # the fold takes it (or refuses it): then the log
                out.events.append(event)
            else:
                self.stats.duplicates += 1
            if isinstance(event, EndEvent):
                del self.slots[event.agent]
                if self.forgets:
                    self._forget(event.run, event.agent, ended=True)
        else:
            raise FoldError(f"{event.kind} events are the service's own; not accepted")

    def _position(self, slot: AgentSlot) -> AgentState:
        return self.fold.state(slot.run, slot.agent)

    def _obs(self, slot: AgentSlot, event: ObsEvent, out: Outcome) -> None:
        st = self._position(slot)
        if event == slot.last_obs or (event.t != 0 and event.t <= st.t):
            # a repeated publish: answer with the action already decided, count nothing
            self.stats.retries += 1
            recent = slot.recent.get((st.episode, event.t))
            if recent is not None:
                out.actions.append(recent)
            elif event.t == st.t and not slot.paused and not st.decided:
                self._decide(slot, out)  # it waited (for a pause a restart forgot): decide now
            return
        if not self.fold.apply(event):  # the fold knows it already: a retry after a restart
            self.stats.retries += 1
            recent = slot.recent.get((st.episode, event.t))
            if recent is not None:
                out.actions.append(recent)
            return
        slot.last_obs = event
        out.events.append(event)
        if not slot.paused:
            self._decide(slot, out)

    def _decide(self, slot: AgentSlot, out: Outcome) -> None:
        action = self.fold.act(slot.run, slot.agent)
        out.events.append(action)
        slot.remember(self._position(slot).episode, action)
        self.stats.actions += 1
        out.actions.append(action)

    def _control(self, control: protocol.Control, now: float, out: Outcome) -> None:
        slot = self.slots.get(control.agent)
        if slot is None:
            raise Refused("no-run", f"control for agent {control.agent!r}, which has no run here")
        st = self._position(slot)
        slot.seen = now
        if control.command == "pause":
            slot.paused = True
        elif control.command == "resume":
            slot.paused = False
            if st.t >= 0 and not st.decided:
                self._decide(slot, out)  # the observation that waited gets its action
        else:
            if control.command == "strategy" and control.value not in STRATEGIES:
                raise FoldError(
                    f"unknown strategy {control.value!r}; allowed: {', '.join(STRATEGIES)}"
                )
            phase = PhaseEvent(
                run=slot.run,
                agent=control.agent,
                t=max(st.t, 0),
                phase=control.value if control.command == "phase" else None,
                strategy=control.value if control.command == "strategy" else None,
            )
            if self.fold.apply(phase):
                out.events.append(phase)

    # -- what the caller fetched ----------------------------------------------------------
    def adopt(self, need: Need, states: Mapping[tuple[str, str], AgentState], now: float) -> None:
        """Hand over what ``need`` asked for: the agent's runs from the log (a shard's claim;
        they replace what the fold had of the agent) or the parked run (empty: it is gone)."""
        agent = need.agent
        if need.run is not None:
            self.away.pop(agent, None)
            st = states.get((need.run, agent))
            if st is None or st.ended:
                if st is not None and self.forgets:
                    self.gone.add(need.run, agent, digest(st.run), ended=True)
                return
            self.fold.attach(st)
            slot = self.slots[agent] = AgentSlot(need.run, agent, seen=now)
            self._recall_from_fold(slot)
            self.stats.returned += 1
            return
        self.reload(agent, states, now)
        self.held[agent] = now

    def reload(self, agent: str, states: Mapping[tuple[str, str], AgentState], now: float) -> None:
        """Replace every run of ``agent`` by ``states`` (folded from the log), its running
        run (the latest not ended) in a fresh slot."""
        for key in [k for k, _ in self.fold.positions() if k[1] == agent]:
            self.fold.detach(*key)
        self.gone.forget_agent(agent)
        self.slots.pop(agent, None)
        running = [run for (run, _a), st in states.items() if not st.ended]
        for (run, _a), st in states.items():
            if not self.forgets or (running and run == running[-1]):
                self.fold.attach(st)
            else:
                self.gone.add(run, agent, digest(st.run), ended=st.ended)
        if running:
            slot = self.slots[agent] = AgentSlot(running[-1], agent, seen=now)
            self._recall_from_fold(slot)

    def let_go(self, agent: str) -> None:
        """Forget ``agent`` (its claim is let go; the log keeps every event of it)."""
        self.held.pop(agent, None)
        self.slots.pop(agent, None)
        self.away.pop(agent, None)
        self.gone.forget_agent(agent)
        for key in [k for k, _ in self.fold.positions() if k[1] == agent]:
            self.fold.detach(*key)

    def keep(self, state: AgentState, now: float) -> None:
        """Undo the parking of ``state`` (it could not be kept where parked agents wait)."""
        run, agent = state.run.run, state.run.agent
        self.away.pop(agent, None)
        self.fold.attach(state)
        slot = self.slots[agent] = AgentSlot(run, agent, seen=now)
        self._recall_from_fold(slot)
        if self.shard:
            self.held[agent] = now
        self.stats.parked -= 1

    def unstorable(self, events: Iterable[Event]) -> None:
        """The store refused ``events``: refuse them up front when they come again (an
        adapter re-sends what it was not answered for)."""
        for e in events:
            self.refused_by_store[repr(e)] = None
            while len(self.refused_by_store) > MAX_UNSTORABLE:
                self.refused_by_store.popitem(last=False)

    def running(self, agent: str) -> bool:
        return agent in self.slots

    def answers(self, agent: str) -> bool:
        """Whether this host speaks for ``agent`` (a shard: it holds it)."""
        return not self.shard or agent in self.held

    def summaries(self, agent: str | None = None) -> list[dict[str, Any]]:
        """The state of every run of ``agent`` (None: of every agent) it speaks for, as the
        state reply lists them: the fold's summary, paused, running."""
        out = []
        for (run, a), _pos in self.fold.positions():
            if (agent is None or a == agent) and self.answers(a):
                slot = self.slots.get(a)
                mine = slot is not None and slot.run == run
                paused = slot is not None and mine and slot.paused
                out.append({**self.fold.summary_of(run, a), "paused": paused, "running": mine})
        return out

    def need_for(self, agent: str) -> Need | None:
        """What to fetch before the host can say anything of ``agent`` (a state query)."""
        if self.shard:
            return None if agent in self.held else Need(agent)
        away = self.away.get(agent)
        return None if away is None else Need(agent, away[0])

    # -- after a restart ------------------------------------------------------------------
    def recall(self, tail: Iterable[Event]) -> None:
        """After a restart: ``tail`` (the log's latest events) gives each running agent its
        last observation and actions, so that the adapter's retry of the observation it was
        waiting on gets that action again (and a retried obs(0) is no new episode)."""
        for e in tail:
            slot = self.slots.get(e.agent)
            if slot is None or slot.run != e.run:
                continue
            st = self.fold.state(e.run, e.agent)
            if isinstance(e, ObsEvent) and e.t == st.t:
                slot.last_obs = e
                self.fold.recall(e)  # what a replay by columns does not read: mask, raw
            elif isinstance(e, ActionEvent) and st.last_action == (e.t, e.a):
                slot.recent[(st.episode, e.t)] = e
        for slot in self.slots.values():  # older than the tail: the fold still knows a(t)
            self._recall_from_fold(slot)

    def _recall_from_fold(self, slot: AgentSlot) -> None:
        st = self._position(slot)
        last = st.last_action
        if last is not None and (st.episode, last[0]) not in slot.recent:
            slot.recent[(st.episode, last[0])] = ActionEvent(
                run=slot.run, agent=slot.agent, t=last[0], a=last[1], mode="recalled"
            )

    # -- time -----------------------------------------------------------------------------
    def sweep(self, now: float) -> Outcome:
        """End runs silent for ``limits.abandon_after_s``; park agents idle for
        ``limits.idle_after_s`` (``Outcome.parked``); a shard lets go of idle agents with no
        running run (``Outcome.released``)."""
        out = Outcome()
        abandon = self.limits.abandon_after_s
        if abandon > 0:
            for slot in list(self.slots.values()):
                if now - slot.seen >= abandon:
                    self._end(slot.run, slot.agent, now - slot.seen, out)
            for agent, (run, seen) in list(self.away.items()):  # parked: the log only
                if now - seen >= abandon:
                    out.events.append(EndEvent(run=run, agent=agent))
                    del self.away[agent]
                    self.gone.add(run, agent, UNKNOWN, ended=True)
                    self._abandoned(run, agent, now - seen, out)
        idle = self.limits.idle_after_s
        if self.parks:
            for slot in list(self.slots.values()):
                if now - slot.seen >= idle:
                    out.parked.append(self.fold.detach(slot.run, slot.agent))
                    del self.slots[slot.agent]
                    if self.shard:
                        self.let_go(slot.agent)  # let go once it is parked (the caller)
                    else:
                        self.away[slot.agent] = (slot.run, slot.seen)
                    self.stats.parked += 1
        if self.shard and idle > 0:
            for agent, seen in list(self.held.items()):
                if agent not in self.slots and now - seen >= idle:
                    out.released.append(agent)
                    self.let_go(agent)
        return out

    def orphan(self, run: str, agent: str, silent: float, now: float) -> Outcome:
        """(Shard, once it holds ``agent``.) A run nobody served for ``silent`` seconds: it
        counts as silent since then, and is ended where it is not the agent's running one."""
        out = Outcome()
        self.stats.taken += 1
        slot = self.slots.get(agent)
        if slot is not None and slot.run == run:
            slot.seen = now - silent  # silent since its last step
        elif self.fold.knows(run, agent):
            self._end(run, agent, silent, out)
        else:
            gone = self.gone.get(run, agent)
            if gone is not None and not gone.ended:  # a replaced run: the log's alone
                out.events.append(EndEvent(run=run, agent=agent))
                self.gone.add(run, agent, gone.digest, ended=True)
                self._abandoned(run, agent, silent, out)
        return out

    def _end(self, run: str, agent: str, silent: float, out: Outcome) -> None:
        slot = self.slots.get(agent)
        if slot is not None and slot.run == run:
            del self.slots[agent]
        end = EndEvent(run=run, agent=agent)
        if self.fold.apply(end):  # the fold first: the log holds only what it takes
            out.events.append(end)
            self._abandoned(run, agent, silent, out)
            if self.forgets:
                self._forget(run, agent, ended=True)

    def _abandoned(self, run: str, agent: str, silent: float, out: Outcome) -> None:
        self.stats.abandoned += 1
        out.abandoned.append((run, agent, silent))
