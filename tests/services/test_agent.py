"""The agent host alone (no zenoh, no database): random mixes of valid and hostile messages
leave stored events that a fresh fold takes one by one, and a fresh host fed those events
decides the same actions; and the host's rules, one by one."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
    event_to_dict,
)
from sct_model.fold import AgentState, Fold
from sensorimotor.services import protocol
from sensorimotor.services.agent import AgentHost, Message
from sensorimotor.services.limits import DEFAULT_LIMITS
from sensorimotor.services.outcome import Need, Outcome

N_ACTIONS, N_SENSORS = 3, 3
AGENTS = ("a", "b", "c")
LIMITS = replace(DEFAULT_LIMITS, max_live_agents=2, idle_after_s=50.0, abandon_after_s=200.0)


def run_event(agent: str, run: str = "r", n_actions: int = N_ACTIONS) -> RunEvent:
    return RunEvent(
        run=f"{run}-{agent}",
        agent=agent,
        world="w",
        n_actions=n_actions,
        n_sensors=N_SENSORS,
        histories=(1, 2),
        seed=7,
    )


@dataclass
class Keeper:
    """The caller's side of the host in a test: stores what it decides (a list as the log),
    keeps parked states, grants every claim from what is stored."""

    host: AgentHost
    stored: list[Event] = field(default_factory=list)
    published: list[ActionEvent] = field(default_factory=list)
    parked: dict[tuple[str, str], AgentState] = field(default_factory=dict)
    refusals: list[str] = field(default_factory=list)

    def settle(self, out: Outcome) -> None:
        self.stored += out.events
        self.published += out.actions
        for st_ in out.parked:
            self.parked[(st_.run.run, st_.run.agent)] = st_
        if out.refusal is not None:
            self.refusals.append(out.refusal.reason)
            assert not out.refusal.internal, out.refusal.why

    def take(self, message: Message, now: float) -> None:
        out = self.host.take(message, now)
        if out.needs is not None:
            assert not out.events and not out.actions
            out = self.host.take_with(out.needs, self.fetch(out.needs), message, now)
            assert out.needs is None
        self.settle(out)

    def receive(self, key: str, payload: bytes, now: float) -> None:
        out = self.host.receive(key, payload, now)
        if out.needs is not None:
            message = protocol.decode_event(payload) if "control" not in key else None
            if message is None:
                message = protocol.decode_control(payload)
            out = self.host.take_with(out.needs, self.fetch(out.needs), message, now)
        self.settle(out)

    def fetch(self, need: Need) -> dict[tuple[str, str], AgentState]:
        if need.run is not None:
            parked = self.parked.pop((need.run, need.agent), None)
            return {} if parked is None else {(need.run, need.agent): parked}
        fold = Fold()  # a claim: every run of the agent as "the log" holds it
        for e in self.stored:
            if e.agent == need.agent:
                fold.apply(e)
        return dict(fold.agents)


def message_for(draw: st.DrawFn, t: dict[str, int]) -> tuple[str, Any]:
    """("take", Message), ("receive", (key, payload)) or ("sweep", seconds)."""
    agent = draw(st.sampled_from(AGENTS))
    ids = {"run": f"r-{agent}", "agent": agent}
    what = draw(
        st.sampled_from(
            ("next",) * 12
            + ("run", "obs0", "obs", "action", "reward", "reward", "object", "phase", "control")
            + ("pause", "resume", "end", "other run", "bytes", "nul", "sweep")
        )
    )
    tt = draw(st.integers(0, 4))
    if what == "next" and agent not in t:  # a run first
        t[agent] = -1
        return "take", run_event(agent)
    if what == "next":
        t[agent] = t[agent] + 1 if draw(st.integers(0, 6)) else 0
        mask = draw(st.sampled_from((None, (True, False, True), (False, True, True))))
        return "take", ObsEvent(**ids, t=t[agent], s=draw(st.integers(0, N_SENSORS - 1)), mask=mask)
    if what == "run":
        return "take", run_event(agent)
    if what == "other run":
        return "take", run_event(agent, n_actions=N_ACTIONS + 1)
    if what == "obs0":
        return "take", ObsEvent(**ids, t=0, s=draw(st.integers(0, N_SENSORS - 1)))
    if what == "obs":
        return "take", ObsEvent(**ids, t=tt, s=draw(st.integers(0, N_SENSORS + 1)))
    if what == "action":
        episode = draw(st.sampled_from((None, 1, 2)))
        return "take", ActionEvent(**ids, t=tt, a=draw(st.integers(0, N_ACTIONS)), episode=episode)
    if what == "reward":
        tt = max(0, t.get(agent, 0) - draw(st.integers(0, 2)))
        return "take", RewardEvent(**ids, t=tt, value=draw(st.sampled_from((1, -1))))
    if what == "object":
        return "take", ObjectEvent(**ids, t=tt, label=draw(st.sampled_from(("can", "box", None))))
    if what == "phase":
        name = draw(st.sampled_from(("schema", "random", "nonsense")))
        return "take", PhaseEvent(**ids, t=tt, strategy=name)
    if what == "control":
        command = draw(st.sampled_from(protocol.COMMANDS))
        value = (
            draw(st.sampled_from(("random", "learn", "nope")))
            if command in ("phase", "strategy")
            else None
        )
        return "take", protocol.Control(agent, command, value)
    if what in ("pause", "resume"):
        return "take", protocol.Control(agent, what)
    if what == "end":
        return "take", EndEvent(**ids)
    if what == "sweep":
        return "sweep", draw(st.sampled_from((1.0, 60.0, 250.0)))
    if what == "nul":  # text no store can hold, and a key of another agent
        bad = {**event_to_dict(ObsEvent(**ids, t=0, s=0)), "object": "can\x00"}
        key = draw(st.sampled_from((f"sct/{agent}/obs", "sct/x\x00y/obs", f"sct/{agent}/run")))
        return "receive", (key, protocol.encode(bad))
    payload = draw(st.binary(max_size=24) | st.just(protocol.encode({"kind": "obs", **ids})))
    return "receive", (f"sct/{agent}/{draw(st.sampled_from(protocol.INBOUND))}", payload)


@st.composite
def sessions(draw: st.DrawFn) -> list[tuple[str, Any]]:
    t: dict[str, int] = {}
    return [message_for(draw, t) for _ in range(draw(st.integers(1, 120)))]


def drive(mode: str, script: list[tuple[str, Any]]) -> Keeper:
    host = AgentHost(limits=LIMITS, parks=mode != "plain", shard=mode == "shard")
    keeper, now = Keeper(host), 0.0
    for how, what in script:
        now += 0.5
        if how == "take":
            keeper.take(what, now)
        elif how == "receive":
            keeper.receive(*what, now)
        else:
            now += what
            keeper.settle(host.sweep(now))
    return keeper


def replayed(stored: list[Event]) -> Keeper:
    """A fresh host fed the stored events (its own actions left out): paused where an
    observation waited for its action, resumed where an action of a paused agent was stored."""
    host = AgentHost()
    fresh, paused = Keeper(host), set()
    for i, e in enumerate(stored):
        if isinstance(e, ActionEvent):
            if e.agent in paused:
                fresh.take(protocol.Control(e.agent, "resume"), 0.0)
                paused.discard(e.agent)
            continue
        if isinstance(e, ObsEvent):
            nxt = stored[i + 1] if i + 1 < len(stored) else None
            waits = not (isinstance(nxt, ActionEvent) and nxt.agent == e.agent and nxt.t == e.t)
            if waits and e.agent not in paused:
                fresh.take(protocol.Control(e.agent, "pause"), 0.0)
                paused.add(e.agent)
        fresh.take(e, 0.0)  # (paused, its action comes with the resume at the action)
    return fresh


PROPERTY = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck)
)


@PROPERTY
@given(st.sampled_from(("plain", "parking", "shard")), sessions())
def test_what_the_host_stores_folds_and_a_fresh_host_decides_the_same(
    mode: str, script: list[tuple[str, Any]]
) -> None:
    keeper = drive(mode, script)
    fold = Fold()
    for e in keeper.stored:  # every stored event is new to a fold that took those before
        assert fold.apply(e), e
    decided = [e for e in keeper.stored if isinstance(e, ActionEvent)]
    first: dict[tuple[str, str, int | None, int], ActionEvent] = {}
    for a in keeper.published:  # a retry is answered with the action already decided
        if a.mode != "recalled":  # (one the fold recalls after a return has no episode)
            first.setdefault((a.run, a.agent, a.episode, a.t), a)
    assert list(first.values()) == decided
    recalled = {(a.run, a.agent, a.t, a.a) for a in keeper.published if a.mode == "recalled"}
    assert recalled <= {(a.run, a.agent, a.t, a.a) for a in decided}
    fresh = replayed(keeper.stored)
    assert fresh.stored == keeper.stored
    assert fresh.published == decided
    assert not any(r == "internal" for r in keeper.refusals)


def test_nul_and_control_characters_are_refused_when_decoded_and_counted() -> None:
    keeper = Keeper(AgentHost())
    keeper.take(run_event("a"), 0.0)
    good = event_to_dict(ObsEvent(run="r-a", agent="a", t=0, s=0))
    for change in ({"object": "can\x00"}, {"run": "x\x00y"}, {"object": "tab\there"}):
        keeper.receive("sct/a/obs", protocol.encode({**good, **change}), 1.0)
    keeper.receive("sct/a\x00/obs", protocol.encode({**good, "agent": "a\x00"}), 1.0)
    keeper.receive(
        "sct/a/run", protocol.encode({**event_to_dict(run_event("a")), "world": "w\x1b"}), 1.0
    )
    control = {"kind": "control", "agent": "a", "command": "phase", "value": "x\x7f"}
    keeper.receive("sct/a/control", protocol.encode(control), 1.0)
    assert keeper.refusals == ["bad-text"] * 6
    assert keeper.host.stats.rejected == 6
    assert [e.kind for e in keeper.stored] == ["run"]


def test_a_shard_claims_only_admitted_runs_and_holds_at_most_its_bound() -> None:
    host = AgentHost(limits=LIMITS, shard=True)
    keeper = Keeper(host)
    bad = replace(run_event("a"), histories=(1,), config={"strategy": "nope"})
    assert host.take(bad, 0.0).refusal is not None  # refused before any claim
    assert host.held == {}
    out = host.take(ObsEvent(run="r-z", agent="z", t=0, s=0), 0.0)
    assert out.needs == Need("z")  # a claim, to look: nothing runs there, so let go at once
    out = host.take_with(out.needs, {}, ObsEvent(run="r-z", agent="z", t=0, s=0), 0.0)
    assert out.released == ["z"] and out.refusal is not None and host.held == {}
    for agent in ("a", "b"):
        keeper.take(run_event(agent), 1.0)
    keeper.take(EndEvent(run="r-a", agent="a"), 2.0)
    out = host.take(run_event("c"), 3.0)  # at the bound: the idle ended one makes room
    assert out.released == [] and out.needs == Need("c", room="a")  # once the claim is granted
    out = host.take_with(out.needs, {}, run_event("c"), 3.0)
    assert out.released == ["a"]
    assert list(host.held) == ["b", "c"]
    refused = host.take(run_event("d"), 4.0)  # both run: no room, no claim
    assert refused.refusal is not None and refused.refusal.reason == "too-many-agents"
    assert refused.needs is None and list(host.held) == ["b", "c"]
    swept = host.sweep(4.0 + LIMITS.idle_after_s)  # idle: parked, and let go
    assert {s.run.agent for s in swept.parked} == set() and swept.released == []
    parks = AgentHost(limits=LIMITS, shard=True, parks=True)
    Keeper(parks).take(run_event("e"), 0.0)
    assert [s.run.agent for s in parks.sweep(LIMITS.idle_after_s).parked] == ["e"]
    assert parks.held == {}
