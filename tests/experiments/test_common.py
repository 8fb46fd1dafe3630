"""The pieces the experiments share: the agent they host and the context-free frequencies."""

from __future__ import annotations

import pytest

from sct_model.events import ActionEvent, EndEvent, ObsEvent, RunEvent
from sensorimotor.adapters.sim.twins import TwinsWorld
from sensorimotor.experiments.common import EventLog, Frequencies, make_agent
from sensorimotor.services.driver import drive


def test_frequencies_per_object() -> None:
    freq = Frequencies(n_actions=2, n_sensors=3)
    for a, s in [(0, 1), (0, 1), (0, 2), (1, 0)]:
        freq.add("can", a, s)
    assert freq.p_sensor("can", 1) == pytest.approx(0.5)
    assert freq.p_action("can", 0, 1) == pytest.approx(2 / 3)
    assert freq.p_action("can", 1, 0) == 1.0
    assert freq.p_sensor("box", 0) == 0.0  # never met: it predicts nothing
    freq.add("box", 0, 0)
    assert freq.p_action("box", 1, 0) == 0.0  # never tried with it


def test_the_agent_logs_its_run_in_batches_and_ends_it() -> None:
    batches: list[list[object]] = []
    log = EventLog(lambda batch: batches.append(list(batch)), batch=50, keep=True)
    world = TwinsWorld()
    agent = make_agent(log, world, run="t-s1", seed=1, histories=(1, 2), config={"x": 1})
    drive(world, agent, 40, seed=1, raw=False)
    agent.end()
    events = [e for batch in batches for e in batch]
    assert events == log.events and len(batches) >= 2
    run = events[0]
    assert isinstance(run, RunEvent) and run.agent == "sim" and run.histories == (1, 2)
    assert run.world == world.name and run.config == {"x": 1}
    assert isinstance(events[-1], EndEvent)
    assert sum(isinstance(e, ActionEvent) for e in events) == 40
    assert all(e.raw is None for e in events if isinstance(e, ObsEvent))
    assert agent.verify_share(log.events) == 1.0
