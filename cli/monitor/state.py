"""What the monitor shows, as a pure state: events, liveliness changes and state replies in.

:class:`MonitorState` ingests decoded events (``ingest_event``), raw bus messages
(``ingest_message``: a key and its payload, decoded here and counted as malformed when they do
not decode), liveliness changes (``ingest_liveliness``) and the service's state replies
(``ingest_state``).  It does no I/O and reads no clock: every call takes ``now`` (seconds, any
monotonic origin), so a test can script a stream and a replay can run on its own clock.

Per agent (:class:`AgentView`) it keeps the current run, its world's labels, phase and
strategy, the last :data:`ROWS` steps (action, mode, the observation that completed the step,
reward or penalty, the object in front), step and reward rates, and the streaks of consecutive
rewarded steps (:class:`Streaks`).  The model figures (SMCs per history length, belief) come
from the latest state reply for the agent's run.  Totals (steps, rewards, penalties) are the
reply's count plus what the bus showed since that reply, or the bus's own count when that is
larger: a monitor started in the middle of a run shows the totals of the log, and one that saw
everything is not held back by the reply's age.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.cli.monitor.labels import NUMBERS, Labels, labels_for
from sensorimotor.services import protocol

ROWS = 300
"""Steps remembered per agent: the window of the sparklines and of the recent reward rate."""
STALE_S = 3.0
"""A service that has not answered a state query for this long is shown as not answering."""
LAG_NOTE_S = 5.0
"""For how long the header says the monitor skipped messages to keep up."""
BELIEF_POINTS = 120
"""State replies remembered per agent for the belief sparkline."""


class Rate:
    """Events per second over the last ``window`` seconds, counted in buckets of ``bucket`` s."""

    def __init__(self, window: float = 5.0, bucket: float = 0.25) -> None:
        self.window = window
        self.bucket = bucket
        self._buckets: deque[list[float]] = deque()
        self._first: float | None = None
        self.total = 0

    def add(self, now: float, n: int = 1) -> None:
        self.total += n
        if self._first is None:
            self._first = now
        start = now - (now % self.bucket)
        if self._buckets and self._buckets[-1][0] == start:
            self._buckets[-1][1] += n
        else:
            self._buckets.append([start, float(n)])
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self._buckets and self._buckets[0][0] <= now - self.window - self.bucket:
            self._buckets.popleft()

    def per_second(self, now: float) -> float | None:
        """The rate, or None before there is a time span to measure it over."""
        if self._first is None:
            return None
        self._trim(now)
        span = min(self.window, now - self._first)
        if span <= 0:
            return None
        count = sum(n for start, n in self._buckets if start > now - self.window - self.bucket)
        return count / max(span, self.bucket)


@dataclass
class StepRow:
    """One step (c(t), a(t), s(t+1)) as the bus showed it."""

    episode: int
    t: int
    a: int | None = None
    mode: str | None = None
    s_next: int | None = None
    rewarded: bool = False
    penalized: bool = False
    object: str | None = None
    """The object in front when a(t) was chosen (the ground truth of obs t)."""


@dataclass
class Streaks:
    """Runs of consecutive rewarded steps with the same object in front (Fig. 6).

    A streak is a run of steps t, t+1, t+2, ... of one episode each of which was rewarded,
    with the same object in front; a step without a reward, a penalty, a new episode or
    another object ends it.  Under the pusher's observer (III-B-3) a streak is a sequence of
    correct pushes: lowering the right arm, then moving the right way with it lowered.  The
    paper's Fig. 6 plots the maximum number of consecutive such episodes per object; ``best``
    is that maximum per object label (``"-"`` for steps with no object)."""

    current: int = 0
    object: str | None = None
    best: dict[str, int] = field(default_factory=dict)
    _episode: int = -1
    _last_t: int = -2

    @property
    def longest(self) -> int:
        return max(self.best.values(), default=0)

    def feedback(self, episode: int, t: int, value: int, obj: str | None) -> None:
        same = episode == self._episode
        if value < 0:
            if not same or t >= self._last_t:
                self.current = 0
                self._last_t = -2
            return
        if same and t <= self._last_t:
            return  # a late reward for a step already counted or passed over
        if same and t == self._last_t + 1 and obj == self.object and self.current:
            self.current += 1
        else:
            self.current = 1
        self._episode, self._last_t, self.object = episode, t, obj
        key = obj or "-"
        self.best[key] = max(self.best.get(key, 0), self.current)


@dataclass
class AgentView:
    """One agent as the monitor sees it."""

    agent: str
    run: str | None = None
    world: str | None = None
    labels: Labels = NUMBERS
    histories: tuple[int, ...] = ()
    phase: str | None = None
    strategy: str | None = None
    paused: bool = False
    owner: str | None = None
    """The service that answers this agent (its state replies name it)."""
    ended: bool = False
    episode: int = 0
    """Episodes seen (obs with t = 0)."""
    t: int = -1
    s: int | None = None
    object: str | None = None
    """Ground truth: the object label of the latest observation (or the latest object
    event when observations carry none)."""
    placed: str | None = None
    last_object: tuple[int, str | None] | None = None
    """(t, label) of the latest object event."""
    steps_seen: int = 0
    rewards_seen: int = 0
    penalties_seen: int = 0
    events: int = 0
    repeated: int = 0
    """Retried publishes seen again (not counted twice)."""
    modes: dict[str, int] = field(default_factory=dict)
    rows: OrderedDict[tuple[int, int], StepRow] = field(default_factory=OrderedDict)
    streaks: Streaks = field(default_factory=Streaks)
    step_rate: Rate = field(default_factory=Rate)
    last_event_at: float | None = None
    summary: dict[str, Any] | None = None
    """The latest state reply for this agent's run (``AgentState.summary`` + paused/running)."""
    summary_at: float | None = None
    belief_trace: dict[int, deque[float]] = field(default_factory=dict)
    """Per history length h, per state reply: the belief in the object in front (the last
    :data:`BELIEF_POINTS` replies)."""

    seen_at_summary: tuple[int, int, int] = (0, 0, 0)
    """(steps, rewards, penalties) seen on the bus when the latest state reply came."""

    # -- merged figures ---------------------------------------------------------------------
    def _merged(self, name: str, seen: int, at_summary: int) -> int:
        """The reply's count plus what the bus showed since, or the bus's count if larger."""
        value = (self.summary or {}).get(name)
        if not isinstance(value, int) or isinstance(value, bool):
            return seen
        return max(seen, value + seen - at_summary)

    @property
    def steps(self) -> int:
        return self._merged("steps", self.steps_seen, self.seen_at_summary[0])

    @property
    def rewards(self) -> int:
        return self._merged("rewards", self.rewards_seen, self.seen_at_summary[1])

    @property
    def penalties(self) -> int:
        return self._merged("penalties", self.penalties_seen, self.seen_at_summary[2])

    def recent(self, n: int) -> list[StepRow]:
        """The last ``n`` steps, oldest first."""
        rows = list(self.rows.values())
        return rows[-n:] if n > 0 else []

    def recent_rate(self, n: int = ROWS) -> tuple[float, float] | None:
        """Rewards and penalties per 100 steps over the last ``n`` steps with an action."""
        rows = [r for r in self.recent(n) if r.a is not None]
        if not rows:
            return None
        k = 100.0 / len(rows)
        return sum(r.rewarded for r in rows) * k, sum(r.penalized for r in rows) * k

    def histories_table(self) -> dict[int, dict[str, int]]:
        """{h: {smcs, contexts, possible_smcs}} from the latest state reply."""
        raw = (self.summary or {}).get("histories") or {}
        out: dict[int, dict[str, int]] = {}
        if isinstance(raw, Mapping):
            for h, figures in raw.items():
                if isinstance(figures, Mapping):
                    out[int(h)] = {k: int(v) for k, v in figures.items() if isinstance(v, int)}
        return dict(sorted(out.items()))

    def object_smcs(self) -> dict[str, dict[int, int]]:
        """{label: {h: SMCs counted with that object in front}}."""
        raw = (self.summary or {}).get("objects") or {}
        out: dict[str, dict[int, int]] = {}
        if isinstance(raw, Mapping):
            for label, per_h in raw.items():
                if isinstance(per_h, Mapping):
                    out[str(label)] = {int(h): int(n) for h, n in per_h.items()}
        return out

    def belief(self) -> dict[int, dict[str, float]]:
        """{h: {label: p}} from the latest state reply (Fig. 5)."""
        raw = (self.summary or {}).get("belief") or {}
        out: dict[int, dict[str, float]] = {}
        if isinstance(raw, Mapping):
            for h, values in raw.items():
                if isinstance(values, Mapping):
                    out[int(h)] = {str(k): float(v) for k, v in values.items()}
        return dict(sorted(out.items()))

    # -- events -----------------------------------------------------------------------------
    def _row(self, t: int) -> StepRow:
        key = (self.episode, t)
        row = self.rows.get(key)
        if row is None:
            row = self.rows[key] = StepRow(self.episode, t, object=self.object)
            while len(self.rows) > ROWS:
                self.rows.popitem(last=False)
        return row

    def _repeated(self, event: Event) -> bool:
        """A retried publish (an adapter that got no action in time sends its observation,
        and what came before it, again): the service logs it once, so it is shown once."""
        if isinstance(event, ObsEvent):
            return event.t == self.t and event.s == self.s
        if isinstance(event, ActionEvent | RewardEvent):
            row = self.rows.get((self.episode, event.t))
            if row is None:
                return False
            if isinstance(event, ActionEvent):
                return row.a == event.a
            return row.rewarded if event.value > 0 else row.penalized
        if isinstance(event, ObjectEvent):
            return (event.t, event.label) == self.last_object
        return isinstance(event, EndEvent) and self.ended

    def apply(self, event: Event, now: float) -> None:
        self.last_event_at = now
        if self._repeated(event):
            self.repeated += 1
            return
        self.events += 1
        if isinstance(event, ObsEvent):
            self.object = event.object if event.object is not None else self.placed
            if event.t == 0:
                self.episode += 1
            else:
                prev = self.rows.get((self.episode, event.t - 1))
                if prev is not None:
                    prev.s_next = event.s
                self.steps_seen += 1
                self.step_rate.add(now)
            self.t, self.s = event.t, event.s
        elif isinstance(event, ActionEvent):
            row = self._row(event.t)
            row.a, row.mode = event.a, event.mode
            self.modes[event.mode] = self.modes.get(event.mode, 0) + 1
        elif isinstance(event, RewardEvent):
            row = self._row(event.t)
            if event.value > 0 and not row.rewarded:
                row.rewarded = True
                self.rewards_seen += 1
            elif event.value < 0 and not row.penalized:
                row.penalized = True
                self.penalties_seen += 1
            self.streaks.feedback(self.episode, event.t, event.value, row.object)
        elif isinstance(event, ObjectEvent):
            self.placed = event.label
            self.object = event.label
            self.last_object = (event.t, event.label)
        elif isinstance(event, PhaseEvent):
            self.phase = event.phase or self.phase
            self.strategy = event.strategy or self.strategy
        elif isinstance(event, EndEvent):
            self.ended = True

    def attach(self, summary: dict[str, Any], now: float) -> None:
        """Take a state reply for this agent's run."""
        self.summary = summary
        self.summary_at = now
        self.seen_at_summary = (self.steps_seen, self.rewards_seen, self.penalties_seen)
        if self.run is None:
            self.run = str(summary.get("run"))
        world = summary.get("world")
        if self.world is None and isinstance(world, str):
            self.world = world
            if self.labels == NUMBERS:
                self.labels = labels_for(world, None, None)
        for name in ("phase", "strategy"):
            value = summary.get(name)
            if isinstance(value, str):
                setattr(self, name, value)
        self.paused = bool(summary.get("paused", self.paused))
        owner = summary.get("owner")
        if isinstance(owner, str):
            self.owner = owner
        self.ended = bool(summary.get("ended", self.ended))
        if self.object is not None:
            for h, values in self.belief().items():
                uniform = len(values) > 1 and max(values.values()) == min(values.values())
                if self.object in values and not uniform:  # a uniform belief is no evidence
                    trace = self.belief_trace.setdefault(h, deque(maxlen=BELIEF_POINTS))
                    trace.append(values[self.object])


def _new_view(event: RunEvent) -> AgentView:
    phase = event.config.get("phase")
    strategy = event.config.get("strategy", "schema")
    return AgentView(
        agent=event.agent,
        run=event.run,
        world=event.world,
        labels=labels_for(event.world, event.n_actions, event.n_sensors, event.config),
        histories=tuple(event.histories),
        phase=None if phase is None else str(phase),
        strategy=str(strategy),
    )


@dataclass
class Peer:
    """A process seen through its liveliness token ``sct/live/<role>/<id>``."""

    role: str
    id: str
    alive: bool
    since: float
    """When it last came or went."""


@dataclass
class ServiceView:
    """A service as its state replies describe it."""

    id: str
    stats: dict[str, Any] = field(default_factory=dict)
    last_seq: int = 0
    replied_at: float | None = None
    logged_per_s: float | None = None
    agents: int = 0

    rejected: int = 0
    """Messages the service refused: the reply's ``rejected`` field, else its stats'."""

    def update(self, reply: Mapping[str, Any], now: float) -> None:
        stats = reply.get("stats")
        stats = dict(stats) if isinstance(stats, Mapping) else {}
        before, at = self.stats.get("logged"), self.replied_at
        logged = stats.get("logged")
        if isinstance(before, int) and isinstance(logged, int) and at is not None and now > at:
            self.logged_per_s = max(0.0, (logged - before) / (now - at))
        self.stats = stats
        rejected = reply.get("rejected", stats.get("rejected", 0))
        if isinstance(rejected, Mapping):  # a count per reason
            rejected = sum(v for v in rejected.values() if isinstance(v, int))
        self.rejected = int(rejected) if isinstance(rejected, int | float) else 0
        seq = reply.get("last_seq")
        self.last_seq = int(seq) if isinstance(seq, int) else self.last_seq
        agents = reply.get("agents")
        self.agents = len(agents) if isinstance(agents, list) else 0
        self.replied_at = now


@dataclass
class ReplayInfo:
    """Where a replay of a recorded log stands."""

    where: str
    seq: int = 0
    last_seq: int = 0
    rate: float | None = None
    """The playback rate: a multiple of the recorded time."""
    reached: float | None = None
    """The rate the playback reaches, where it falls short of ``rate`` (None: it keeps up)."""
    paused: bool = False
    done: bool = False
    loop: bool = False
    elapsed_s: float | None = None
    """Recorded seconds from the first event of the log to the one shown."""
    span_s: float | None = None
    """Recorded seconds from the first event to the last."""
    filters: str = ""
    """The filters of the playback, in words ("" for none)."""
    keys: str = ""
    """The keys of an interactive playback, pieces separated by " · " ("" for none)."""


class MonitorState:
    """Everything the dashboard shows (see the module docstring)."""

    def __init__(self, agent: str | None = None, source: str = "", own_id: str | None = None):
        self.focus = agent
        """Only this agent's events and replies are kept (None: every agent)."""
        self.source = source
        self.own_id = own_id
        """This monitor's own liveliness id, left out of the peers."""
        self.agents: dict[str, AgentView] = {}
        self.peers: dict[tuple[str, str], Peer] = {}
        self.services: dict[str, ServiceView] = {}
        self.bus_rate = Rate()
        self.messages = 0
        self.malformed = 0
        self.last_error: str | None = None
        self.dropped_here = 0
        """Messages the monitor's own receive buffer had to drop (it fell behind)."""
        self.skipped = 0
        """Old messages passed over to show the latest (the monitor could not keep up)."""
        self.skipped_at: float | None = None
        self.frame_s: float | None = None
        """How long the last frame took to draw."""
        self.period_s: float | None = None
        """The time a frame may take (1 / refresh)."""
        self.queries = 0
        self.replay: ReplayInfo | None = None
        self.started: float | None = None

    def reset(self) -> None:
        """Forget everything seen (a playback that starts again); the settings stay."""
        MonitorState.__init__(self, self.focus, self.source, self.own_id)

    # -- input ------------------------------------------------------------------------------
    def _touch(self, now: float) -> None:
        if self.started is None:
            self.started = now

    def ingest_message(self, key_expr: str, payload: bytes, now: float) -> None:
        """One message seen on ``sct/*/*``: an event or a control message."""
        self._touch(now)
        self.messages += 1
        self.bus_rate.add(now)
        try:
            agent, topic = protocol.split_key(key_expr)
            if topic == "control":
                self._control(protocol.decode_control(payload, agent), now)
                return
            if topic == "state":
                return  # a query, not a sample
            event = protocol.decode_event(payload, agent, topic)
        except protocol.ProtocolError as exc:
            self.malformed += 1
            self.last_error = f"{key_expr}: {exc}"
            return
        self.ingest_event(event, now)

    def ingest_event(self, event: Event, now: float) -> None:
        """One decoded event (from the bus, or from a log being replayed)."""
        self._touch(now)
        if self.focus is not None and event.agent != self.focus:
            return
        if isinstance(event, RunEvent):
            known = self.agents.get(event.agent)
            if known is None or known.run != event.run:  # else a retried announcement
                self.agents[event.agent] = _new_view(event)
            return
        view = self.agents.get(event.agent)
        if view is None or view.run != event.run:  # a run we did not see start: came late
            view = self.agents[event.agent] = AgentView(agent=event.agent, run=event.run)
        view.apply(event, now)

    def _control(self, control: protocol.Control, now: float) -> None:
        view = self.agents.get(control.agent)
        if view is None or (self.focus is not None and control.agent != self.focus):
            return
        if control.command == "pause":
            view.paused = True
        elif control.command == "resume":
            view.paused = False
        elif control.command == "phase":
            view.phase = control.value
        elif control.command == "strategy":
            view.strategy = control.value

    def ingest_liveliness(self, key_expr: str, alive: bool, now: float) -> None:
        """A liveliness token ``sct/live/<role>/<id>`` appeared (alive) or went away."""
        self._touch(now)
        parts = str(key_expr).split("/")
        if len(parts) != 4 or parts[0] != protocol.ROOT or parts[1] != "live":
            return
        role, ident = parts[2], parts[3]
        if role == "monitor" and ident == self.own_id:
            return
        peer = self.peers.get((role, ident))
        if peer is None:
            self.peers[(role, ident)] = Peer(role, ident, alive, now)
        elif peer.alive != alive:
            peer.alive, peer.since = alive, now

    def query_sent(self, now: float) -> None:
        self._touch(now)
        self.queries += 1

    def ingest_state(self, reply: Mapping[str, Any], now: float) -> None:
        """A state reply of a service: its stats and log size, and every agent's summary."""
        self._touch(now)
        ident = str(reply.get("service", "?"))
        service = self.services.get(ident)
        if service is None:
            service = self.services[ident] = ServiceView(ident)
        service.update(reply, now)
        agents = reply.get("agents")
        if not isinstance(agents, list):
            return
        by_agent: dict[str, list[dict[str, Any]]] = {}
        for summary in agents:
            if isinstance(summary, Mapping) and isinstance(summary.get("agent"), str):
                by_agent.setdefault(summary["agent"], []).append(dict(summary))
        for agent, summaries in by_agent.items():
            if self.focus is not None and agent != self.focus:
                continue
            self._attach(agent, summaries, now)

    def _attach(self, agent: str, summaries: list[dict[str, Any]], now: float) -> None:
        view = self.agents.get(agent)
        if view is not None and view.run is not None:
            mine = [s for s in summaries if s.get("run") == view.run]
            if mine:
                view.attach(mine[-1], now)
                return
            if view.events:
                return  # the service knows other runs of this agent, not the one on the bus
        running = [s for s in summaries if s.get("running")]
        chosen = (running or summaries)[-1]
        if view is None or view.run != chosen.get("run"):
            view = self.agents[agent] = AgentView(agent=agent)
        view.attach(chosen, now)

    def skip(self, n: int, now: float) -> None:
        """``n`` old messages were passed over to catch up with the latest."""
        self.skipped += n
        self.skipped_at = now

    # -- output helpers ---------------------------------------------------------------------
    def lag_note(self, now: float) -> str:
        """A few words when the monitor lags (skipped messages lately, or slow frames)."""
        notes = []
        if self.skipped_at is not None and now - self.skipped_at < LAG_NOTE_S:
            notes.append(f"behind: skipped {self.skipped:,} old messages")
        if self.frame_s is not None and self.period_s and self.frame_s > self.period_s:
            notes.append(f"slow: a frame takes {self.frame_s * 1000:,.0f} ms")
        return " · ".join(notes)

    def views(self) -> list[AgentView]:
        """The agents to show, running ones first, then by id."""
        return sorted(self.agents.values(), key=lambda v: (v.ended, v.agent))

    def live_peers(self, role: str) -> list[Peer]:
        return sorted((p for p in self.peers.values() if p.role == role), key=lambda p: p.id)

    def service_answering(self, ident: str, now: float) -> bool:
        service = self.services.get(ident)
        return bool(
            service is not None
            and service.replied_at is not None
            and now - service.replied_at <= STALE_S
        )

    def service_ids(self) -> list[str]:
        ids = {p.id for p in self.peers.values() if p.role == "service"} | set(self.services)
        return sorted(ids)
