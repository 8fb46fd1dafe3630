"""The live feed with in-process zenoh: a service and an adapter come and go."""

from __future__ import annotations

import argparse
import io
import time
from collections.abc import Callable

import zenoh
from rich.console import Console

import sensorimotor.cli.monitor as monitor_cli
from sensorimotor.adapters.sim.pusher import PUSHER_ACTIONS, PusherWorld
from sensorimotor.cli.monitor import monitor_settings
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.live import LiveFeed, run
from sensorimotor.cli.monitor.live import main as live_main
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ports import free_endpoint
from tests.waiting import CEILING_S, wait_until


def pump_until(feed: LiveFeed, state: MonitorState, done: Callable[[], bool]) -> None:
    def pumped() -> bool:
        feed.pump(state, time.monotonic())
        return done()

    wait_until(pumped, "the monitor's state got there")


def alive(state: MonitorState, role: str, ident: str) -> bool:
    peer = state.peers.get((role, ident))
    return peer is not None and peer.alive


def test_feed_sees_service_and_adapter_come_and_go(session: zenoh.Session) -> None:
    state = MonitorState(own_id="mon")
    with LiveFeed(session, query_every=0.05, monitor_id="mon") as feed:
        with SMCService(session, InMemoryRecorder(), service_id="svc1") as service:
            pump_until(feed, state, lambda: alive(state, "service", "svc1"))
            pump_until(feed, state, lambda: "svc1" in state.services)  # it answers queries
            steps: list[int] = []
            with AgentLink(session, "pusher") as link:
                world = PusherWorld()

                def on_step(t: int, _info: object) -> None:
                    if t == 1:  # the adapter is up while it runs
                        pump_until(feed, state, lambda: alive(state, "adapter", "pusher"))
                    steps.append(t)

                run_world(world, link, steps=60, seed=3, run="r-live", on_step=on_step)
                world.close()
            pump_until(feed, state, lambda: not alive(state, "adapter", "pusher"))
            assert service.wait_idle(CEILING_S)
            view = state.agents["pusher"]
            pump_until(feed, state, lambda: bool(view.summary and view.summary["ended"]))
        pump_until(feed, state, lambda: not alive(state, "service", "svc1"))
        with SMCService(session, InMemoryRecorder(), service_id="svc2"):  # another one comes
            pump_until(feed, state, lambda: alive(state, "service", "svc2"))
            pump_until(feed, state, lambda: "svc2" in state.services)
    assert steps[-1] == 60
    assert view.run == "r-live" and view.world == "pusher" and view.ended
    assert view.steps == 60 and view.steps_seen == 60
    assert view.summary is not None and view.summary["steps"] == 60
    assert view.histories_table()[1]["smcs"] > 0
    assert view.labels.action(1) == "hard left"
    last = view.recent(1)[0]
    assert last.t == 60 and view.labels.action(last.a) in PUSHER_ACTIONS
    # everything logged went by on the bus, once: the run event and what the view applied
    assert state.services["svc1"].last_seq == 1 + view.events
    assert ("monitor", "mon") not in state.peers  # its own token is left out
    assert state.malformed == 0 and state.dropped_here == 0


def test_feed_counts_malformed_messages(session: zenoh.Session) -> None:
    state = MonitorState()
    with LiveFeed(session, query_every=60) as feed:
        time.sleep(0.05)
        session.put(protocol.key("x", "obs"), b"\x01\x02")
        session.put("sct/x", b"not an sct key")  # not matched by sct/*/*: never seen
        pump_until(feed, state, lambda: state.malformed == 1)
    assert state.messages == 1 and "not a MessagePack message" in (state.last_error or "")


def test_render_loop_stops_after_its_duration(session: zenoh.Session) -> None:
    out = io.StringIO()
    console = Console(file=out, width=120, force_terminal=False)
    state = MonitorState(source="test")
    started = time.monotonic()
    with KeyReader(io.StringIO()) as keys:  # not a terminal: no keys, Ctrl-C quits
        assert not keys.tty
        code = run(session, state, console, keys, refresh=20, duration=0.3)
    assert code == 0 and 0.25 < time.monotonic() - started < 30  # it stops (busy or not)
    assert "sct monitor" in out.getvalue() and "Ctrl-C quits" in out.getvalue()
    assert state.queries >= 1


def test_sct_monitor_is_a_client_of_the_service_by_default() -> None:
    p = argparse.ArgumentParser(prog="sct")
    monitor_cli.register(p.add_subparsers(dest="command"))
    bus = monitor_settings(p.parse_args(["monitor"]))
    assert bus.mode == "client" and bus.connect == (DEFAULT_ENDPOINT,)
    bus = monitor_settings(p.parse_args(["monitor", "--mode", "peer", "--connect", "tcp/h:1"]))
    assert bus.mode == "peer" and bus.connect == ("tcp/h:1",)


def test_monitor_main_waits_for_the_service_then_shows_it() -> None:
    endpoint = free_endpoint()
    console = Console(file=io.StringIO(), width=120)
    started = time.monotonic()
    code = live_main(BusSettings(mode="client", connect=(endpoint,)), duration=0.2, console=console)
    assert code == 0
    assert time.monotonic() - started < 30  # nothing listens: it waited, then gave up
    assert "waiting for `sct serve` at " + endpoint in console.file.getvalue()  # type: ignore[attr-defined]
    out = io.StringIO()
    with (
        open_session(BusSettings(listen=(endpoint,))) as server,
        SMCService(server, InMemoryRecorder(), service_id="far"),
    ):
        code = live_main(
            BusSettings(mode="client", connect=(endpoint,)),
            duration=3.0,  # to connect and hear the service's answer, on a busy machine too
            console=Console(file=out, width=120),
        )
    assert code == 0
    (line,) = [line for line in out.getvalue().splitlines() if "far" in line]
    assert "● far" in line and "log 0 events" in line


def test_a_backlog_is_skipped_to_show_the_latest(session: zenoh.Session) -> None:
    """A monitor that cannot keep up passes over what is old, shows the newest step and says
    it lags, rather than showing an ever older past."""
    from sct_model.events import ActionEvent, ObsEvent, RunEvent
    from sensorimotor.cli.monitor.live import KEEP

    state = MonitorState()
    run = RunEvent(
        run="r", agent="fast", world="pusher", n_actions=8, n_sensors=5, histories=(1,), seed=0
    )
    steps = KEEP * 2
    with LiveFeed(session, query_every=60.0) as feed:
        session.put(protocol.key("fast", "run"), protocol.encode_event(run))
        session.put(protocol.key("fast", "obs"), protocol.encode_event(
            ObsEvent(run="r", agent="fast", t=0, s=0)))  # fmt: skip
        for t in range(steps):
            for event in (
                ActionEvent(run="r", agent="fast", t=t, a=t % 8, mode="explore"),
                ObsEvent(run="r", agent="fast", t=t + 1, s=t % 5),
            ):
                session.put(protocol.key("fast", event.kind), protocol.encode_event(event))
        wait_until(lambda: len(feed._samples) >= 2 * steps + 2, "every sample in the feed")
        feed.pump(state, 1.0, budget_s=0.0)  # a frame with no time to spare
        assert state.skipped > 0 and "behind: skipped" in state.lag_note(1.0)
        feed.pump(state, 1.1, budget_s=1.0)
    view = state.agents["fast"]
    assert view.t == steps  # the newest step, not one from the backlog
    assert view.steps_seen < steps  # the old ones were passed over
    assert state.lag_note(10.0) == ""  # and the note goes once it keeps up


def test_the_feed_follows_the_state_pages_to_every_agent(session: zenoh.Session) -> None:
    """A service with more agents than one state page holds: the monitor asks for the pages
    after the first, slower than the service's limit per peer, until it has seen them all;
    following one agent, it asks for that agent alone."""
    from dataclasses import replace

    from sct_model.events import RunEvent
    from sensorimotor.services.limits import DEFAULT_LIMITS
    from sensorimotor.services.state import PAGE

    limits = replace(DEFAULT_LIMITS, runs_per_key_s=0.0, runs_per_peer_s=0.0)
    agents = [f"ag{i:03d}" for i in range(2 * PAGE + 50)]
    with SMCService(session, InMemoryRecorder(), service_id="many", limits=limits) as service:
        for agent in agents:
            event = RunEvent(
                run="r", agent=agent, world="w", n_actions=2, n_sensors=2, histories=(1,), seed=1
            )
            service.handle(protocol.key(agent, "run"), protocol.encode_event(event))
        state = MonitorState(own_id="mon")
        with LiveFeed(session, query_every=0.3, monitor_id="mon") as feed:
            pump_until(feed, state, lambda: set(agents) <= set(state.agents))
            assert service.rejections.as_dict().get("state-rate", 0) == 0
        one = MonitorState(agent="ag007", own_id="mon2")
        with LiveFeed(session, query_every=0.3, monitor_id="mon2") as feed:
            pump_until(feed, one, lambda: "ag007" in one.agents and "many" in one.services)
            assert set(one.agents) == {"ag007"}
