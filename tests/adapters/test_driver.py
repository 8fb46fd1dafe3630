"""The one world loop (services.driver) with the agent in this process, over the real worlds."""

from __future__ import annotations

import threading
from collections import Counter

import pytest

from sct_model import Fold
from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.sim.twins import TwinsWorld
from sensorimotor.adapters.world import Info
from sensorimotor.services.driver import Hook, OnStep, RunReport, Step, drive, run_event
from sensorimotor.services.inprocess import InProcessBrain


def brain(world: PusherWorld | ArenaWorld | TwinsWorld, events: list[Event], seed: int = 3):
    run = run_event(world, run="r", agent="a", seed=seed, config={"phase": "learn"})
    return InProcessBrain(events.append, run)


def test_run_event_is_made_from_the_world() -> None:
    world = PusherWorld()
    event = run_event(world, run="r", agent="a", seed=4, histories=[1, 2], config={"x": 1})
    assert event == RunEvent(
        run="r",
        agent="a",
        world="pusher",
        n_actions=world.n_actions,
        n_sensors=world.n_sensors,
        histories=(1, 2),
        seed=4,
        config={"x": 1},
    )


def test_the_events_come_in_the_services_order_and_fold() -> None:
    world, events = PusherWorld(), []
    report = drive(world, brain(world, events), 400, seed=3)
    kinds = [type(e).__name__ for e in events]
    assert kinds[:3] == ["RunEvent", "ObsEvent", "ActionEvent"]
    # every step: action(t), then reward(t) if any, obs(t+1), object(t+1) if one was put down
    t = 0
    for e in events[2:]:
        if isinstance(e, ActionEvent | RewardEvent):
            assert e.t == t
        elif isinstance(e, ObsEvent):
            t += 1
            assert e.t == t
        elif isinstance(e, ObjectEvent):
            assert e.t == t
    assert t == 400 == report.steps
    assert not isinstance(events[-1], ActionEvent)  # the last observation is not decided on
    fold = Fold()
    for e in events:
        assert fold.apply(e), e


def test_the_report_counts_what_the_events_say() -> None:
    world, events = PusherWorld(), []
    pushes: Counter[tuple[str, str]] = Counter()

    def count(step: Step) -> None:
        if step.info["pushed"] is not None:
            pushes[step.info["pushed"]] += 1

    report = drive(world, brain(world, events), 2_000, [OnStep(count)], seed=1)
    rewards = [e.value for e in events if isinstance(e, RewardEvent)]
    modes = Counter(e.mode for e in events if isinstance(e, ActionEvent))
    assert report.rewards == rewards.count(1) > 0
    assert report.penalties == rewards.count(-1)
    assert report.modes == dict(modes) and sum(modes.values()) == 2_000
    assert {(k, side): n for k, v in report.pushed.items() for side, n in v.items() if n} == pushes
    sides = {"can": "right", "box": "left"}
    n, correct = report.sorting(sides)
    assert n == sum(v for (k, _), v in pushes.items() if k in sides)
    assert correct == pushes[("can", "right")] + pushes[("box", "left")]


def test_the_same_seed_gives_the_same_events() -> None:
    runs = []
    for _ in range(2):
        world, events = ArenaWorld(), []
        drive(world, brain(world, events), 300, seed=8)
        runs.append(events)
    assert runs[0] == runs[1]
    world, other = ArenaWorld(), []
    drive(world, brain(world, other), 300, seed=9)
    assert other != runs[0]


class Order(Hook):
    """Records when each hook point comes, and what the model had counted by then."""

    def __init__(self, agent: InProcessBrain) -> None:
        self.agent = agent
        self.seen: list[tuple[str, int, int]] = []

    def started(self, s: int, info: Info) -> None:
        self.seen.append(("started", 0, self.agent.model.total_steps))

    def deciding(self, t: int) -> bool:
        self.seen.append(("deciding", t, self.agent.model.total_steps))
        return t == 3

    def stepped(self, step: Step) -> None:
        self.seen.append(("stepped", step.t, self.agent.model.total_steps))

    def observed(self, step: Step) -> None:
        self.seen.append(("observed", step.t, self.agent.model.total_steps))


def test_hooks_see_the_step_before_and_after_the_model_counts_it() -> None:
    world, events = PusherWorld(), []
    agent = brain(world, events)
    order = Order(agent)
    report = drive(world, agent, 10, [order], seed=2)
    assert report.steps == 3  # deciding(3) said stop
    assert order.seen[:4] == [
        ("started", 0, 0),
        ("deciding", 0, 0),
        ("stepped", 1, 0),  # the model has not counted the step yet
        ("observed", 1, 1),
    ]
    assert order.seen[-1] == ("deciding", 3, 3)


def test_stop_ends_the_drive_before_the_next_step() -> None:
    world, events = ArenaWorld(), []
    stop = threading.Event()

    def press(step: Step) -> None:
        if step.t == 5:
            stop.set()

    assert drive(world, brain(world, events), 100, [OnStep(press)], stop=stop).steps == 5


def test_without_labels_the_truth_stays_out() -> None:
    world, events = TwinsWorld(), []

    class Swap(Hook):
        def stepped(self, step: Step) -> None:
            if step.t % 7 == 0:
                world.place_object()

    agent = brain(world, events)
    drive(world, agent, 50, [Swap()], seed=1, label=None)
    obs = [e for e in events if isinstance(e, ObsEvent)]
    assert obs and all(e.object is None for e in obs)
    assert not any(isinstance(e, ObjectEvent) for e in events)
    labelled: list[Event] = []
    drive(world, brain(world, labelled), 50, [Swap()], seed=1)
    assert all(e.object is not None for e in labelled if isinstance(e, ObsEvent))
    assert any(isinstance(e, ObjectEvent) for e in labelled)


@pytest.mark.parametrize("raw", [True, False])
def test_raw_readings_go_with_the_observation_if_asked(raw: bool) -> None:
    world, events = ArenaWorld(), []
    drive(world, brain(world, events), 5, seed=1, raw=raw)
    obs = [e for e in events if isinstance(e, ObsEvent)]
    assert all((e.raw is not None) == raw for e in obs)


def test_a_resumed_agent_goes_on_where_the_fold_stands() -> None:
    world, events = PusherWorld(), []
    agent = brain(world, events)
    drive(world, agent, 100, seed=1)
    agent.end()
    assert isinstance(events[-1], EndEvent)
    more: list[Event] = []
    again = InProcessBrain.resume(more.append, agent.fold.copy(), "r", "a")
    report = drive(world, again, 20, seed=2)
    assert report.steps == 20 and isinstance(more[0], ObsEvent) and more[0].t == 0
    assert again.model.total_steps == agent.model.total_steps + 20
    fold = Fold()
    for e in [*events, *more]:
        if isinstance(e, EndEvent):
            continue
        assert fold.apply(e), e


def test_report_defaults() -> None:
    assert RunReport().sorting({"can": "right"}) == (0, 0)


class Swaps(Hook):
    """The experimenter puts another object down every 9 steps."""

    def __init__(self, world: TwinsWorld) -> None:
        self.world = world

    def stepped(self, step: Step) -> None:
        if step.t % 9 == 0:
            self.world.place_object(next(o for o in self.world.objects if o != step.info["object"]))


def test_the_bus_brain_and_the_agent_here_write_the_same_log() -> None:
    """The same world, seed and hooks through the service over zenoh and in this process give
    the same events, object events included: the bus's observations carry the raw readings,
    the service decides on the last observation too, and on the bus the object put down before
    step t+1 goes out before obs(t+1), where the agent here logs it after (as both did before
    the one driver)."""
    from dataclasses import replace

    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.bus import BusSettings, open_session
    from sensorimotor.services.link import AgentLink
    from sensorimotor.services.service import SMCService
    from sensorimotor.store.recorder import InMemoryRecorder

    steps, seed = 60, 4
    recorder = InMemoryRecorder()
    world = TwinsWorld()
    with (
        open_session(BusSettings()) as session,
        SMCService(session, recorder, service_id="same", spin_s=0) as service,
    ):
        with AgentLink(session, "a", spin_s=0) as link:
            report = run_world(world, link, steps=steps, seed=seed, run="r", hooks=[Swaps(world)])
        assert service.wait_idle()
    assert report.steps == steps and report.ended
    on_bus = [s.event for s in recorder.read()]
    here: list[Event] = []
    world = TwinsWorld()
    agent = InProcessBrain(here.append, run_event(world, run="r", agent="a", seed=seed))
    counted = drive(world, agent, steps, [Swaps(world)], seed=seed, raw=False)
    agent.end()
    assert any(isinstance(e, ObjectEvent) for e in here)
    bus = [replace(e, raw=None) if isinstance(e, ObsEvent) else e for e in on_bus]
    assert isinstance(bus[-2], ActionEvent) and bus[-2].t == steps  # decided, never executed
    del bus[-2]
    for i in range(len(bus) - 1):  # object(t+1) after obs(t+1), as the agent here logs them
        if isinstance(bus[i], ObjectEvent) and isinstance(bus[i + 1], ObsEvent):
            bus[i], bus[i + 1] = bus[i + 1], bus[i]
    assert bus == here
    assert (report.rewards, report.penalties, report.modes) == (
        counted.rewards,
        counted.penalties,
        counted.modes,
    )
