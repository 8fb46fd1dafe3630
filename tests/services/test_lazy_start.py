"""A restart folds only the runs that go on (services/start.py): up in seconds whatever the
number of runs in the log, and every other run still answers from the log.  (A full fold of
the same log, as the service started before, took 13.5 CPU s against 0.5 for this start.)"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from sct_model.events import EndEvent, Event, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.agent import AgentHost
from sensorimotor.services.limits import DEFAULT_LIMITS
from sensorimotor.services.parking import LogParking
from sensorimotor.services.service import SMCService
from sensorimotor.services.start import start
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.test_service_edges import Session

RUNS = 20_000
SHAPE = {"histories": (1,)}
UNLIMITED = replace(DEFAULT_LIMITS, runs_per_key_s=0.0, runs_per_peer_s=0.0)
UP_IN_S = 3.0


def runs_of(n: int, agents: int = 4, going: int = 1, steps: int = 1) -> list[Event]:
    """``n`` short runs of ``agents`` agents in turn, each stepped ``steps`` times and
    ended, but the last one of each of the first ``going`` agents (a0, ...: it goes on) and
    one of a1 replaced by a later run; as a service decides them."""
    host = AgentHost(limits=UNLIMITED, forgets=True)
    events: list[Event] = []

    def take(message: Event) -> None:
        out = host.take(message, 0.0)
        assert out.refusal is None, out.refusal
        events.extend(out.events)

    for i in range(n):
        agent, run = f"a{i % agents}", f"r{i:06d}"
        take(RunEvent(run=run, agent=agent, world="w", n_actions=3, n_sensors=2, **SHAPE, seed=i))
        for t in range(steps):
            take(ObsEvent(run=run, agent=agent, t=t, s=(i + t * t) % 2))
        last = i >= n - agents
        if not (last and i % agents < going) and i != 1:  # r000001 (a1): replaced, never ended
            take(EndEvent(run=run, agent=agent))
    return events


def test_a_restart_after_20000_runs_is_up_in_seconds(tmp_path: Path) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        events = runs_of(RUNS)
        for i in range(0, len(events), 8192):
            log.append(events[i : i + 8192])
        began, cpu = time.perf_counter(), time.process_time()
        begun = start(log)
        svc = SMCService(Session(), log, begun.result.fold)  # type: ignore[arg-type]
        for run, agent, code, ended in begun.gone:
            svc.host.gone.add(run, agent, code, ended=ended)
        # CPU seconds (this process's, its threads' and SQLite's): on a busy machine the
        # wall clock also counts the time others had the CPU
        up, wall = time.process_time() - cpu, time.perf_counter() - began
        assert begun.lazy and up < UP_IN_S, f"up in {up:.2f} CPU s ({wall:.2f} s)"
        going = f"r{RUNS - 4:06d}"
        assert list(svc.fold.agents) == [(going, "a0")] and len(svc.host.gone) == RUNS - 1
        assert svc.host.gone.get("r000001", "a1") is not None  # replaced: in the log only
        # the running run goes on; an ended one answers from the log; its announcement again
        # is a duplicate, and its events are refused
        svc.handle("sct/a0/obs", protocol.encode_event(ObsEvent(run=going, agent="a0", t=1, s=1)))
        assert svc.stats.actions == 1
        ended = "r000008"
        page = svc.state("a0", run=ended)["agents"]
        assert page[0]["ended"] and page[0]["steps"] == 0 and page[0]["t"] == 0
        run = RunEvent(run=ended, agent="a0", world="w", n_actions=3, n_sensors=2, **SHAPE, seed=8)
        svc.handle("sct/a0/run", protocol.encode_event(run))
        svc.handle("sct/a0/obs", protocol.encode_event(ObsEvent(run=ended, agent="a0", t=1, s=0)))
        assert svc.stats.duplicates == 1 and svc.rejections.count("no-run") == 1
    # the same start, folded in full (the way a strict start does): the same running run
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        full = replay(log, progress=False).fold
        lazy = start(log).result.fold
        key = (going, "a0")
        assert lazy.summary_of(*key) == full.summary_of(*key)


def test_a_restart_of_many_agents_folds_their_running_runs_in_one_pass(tmp_path: Path) -> None:
    """50 agents, 40 runs each, the last run of ten of them going on: up in seconds (where
    one replay per agent, or of the whole log, was not), with those runs as a full replay
    folds them; one of them parked (a snapshot of its own) comes back from it alike."""
    agents, going = 50, 10
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        events = runs_of(agents * 40, agents, going=going, steps=3)
        for i in range(0, len(events), 8192):
            log.append(events[i : i + 8192])
        cpu = time.process_time()
        begun = start(log)
        up = time.process_time() - cpu
        assert begun.lazy and up < UP_IN_S, f"up in {up:.2f} CPU s"
        full = replay(log, progress=False).fold
        live = [key for key, st in full.agents.items() if not st.ended and key[0] != "r000001"]
        assert len(live) == going and list(begun.result.fold.agents) == live
        assert len(begun.gone) == agents * 40 - going
        for key in live:
            assert begun.result.fold.summary_of(*key) == full.summary_of(*key)
        parked = live[3]
        LogParking(log).park(full, full.agents[parked], log.last_seq())
        again = start(log).result.fold
        assert list(again.agents) == live
        for key in live:
            assert again.summary_of(*key) == full.summary_of(*key)
