"""Every kind of log the project writes verifies 100 %: ``sct demo``, ``sct sim arena|pusher``
and ``sct ev3 run --fake`` (``sct experiment`` in tests/experiments/test_verify_logs.py), with
and without ``--history``; the same seed decides alike under ``sct sim`` and in process; and a
late action of another one-step episode is not taken for this episode's answer."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pytest
import zenoh
from rich.console import Console

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.cli.main import main
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ports import free_endpoint
from tests.waiting import CEILING_S


def verified(db: str, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    """``sct replay --verify`` recomputes every decision, with and without --history; the
    determinism report of the last replay."""
    d: dict[str, Any] = {}
    for extra in ([], ["--history", "1,2,3,4,5"]):
        capsys.readouterr()
        assert main(["replay", "--db", db, "--verify", "--json", *extra]) == 0
        report = json.loads(capsys.readouterr().out)
        d = report["determinism"]
        assert d["decisions"] > 0 and d["share"] == 1.0, d
        assert d["histories"] == "each run's own" and "skipped" not in report
    return d


@pytest.mark.parametrize("world", ["arena", "pusher"])
def test_sct_sim_logs_verify(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], world: str
) -> None:
    db, endpoint = str(tmp_path / "sim.db"), free_endpoint()
    with (
        SqlLog.open(db) as log,
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, log, service_id="sim") as service,
    ):
        argv = ["sim", world, "--steps", "120", "--seed", "2", "--connect", endpoint]
        assert main(argv) == 0
        assert service.wait_idle(CEILING_S)
    verified(db, capsys)
    if world == "pusher":  # the mask is in the log, and no decision left it
        with SqlLog.open(db, create=False) as log:
            events = [s.event for s in log.read()]
        masks = [e.mask for e in events if isinstance(e, ObsEvent)]
        assert all(m is not None for m in masks)
        mask = None
        for e in events:
            if isinstance(e, ObsEvent):
                mask = e.mask
            elif isinstance(e, ActionEvent):
                assert mask is not None and mask[e.a] and e.episode == 1


def test_sct_ev3_run_fake_logs_verify(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.ev3.test_cli import robot_file

    db, endpoint = str(tmp_path / "ev3.db"), free_endpoint()
    with (
        SqlLog.open(db) as log,
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, log, service_id="ev3") as service,
    ):
        argv = ["ev3", "run", "--fake", "--robot", robot_file(tmp_path), "--steps", "25"]
        assert main([*argv, "--connect", endpoint]) == 0
        assert service.wait_idle(CEILING_S)
        assert service.stats.actions == 26
    verified(db, capsys)


def test_sct_demo_logs_verify(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sensorimotor.cli.demo import main as demo

    db = str(tmp_path / "demo.db")
    out = io.StringIO()
    summary = demo(steps=300, seed=1, db=db, console=Console(file=out, width=120))
    assert summary["steps"] == 300 and 0.0 <= summary["recognition"] <= 1.0
    assert "recognition: belief at h=3" in out.getvalue()
    verified(db, capsys)


def test_the_same_seed_decides_alike_under_sct_sim_and_in_process(session: zenoh.Session) -> None:
    from sensorimotor.adapters.sim.pusher import PusherWorld
    from sensorimotor.experiments.common import EventLog, make_agent
    from sensorimotor.experiments.training import train_pusher
    from sensorimotor.services.bridge import run_world

    steps, seed = 150, 7
    recorder = InMemoryRecorder()
    with SMCService(session, recorder, service_id="same") as service:
        with AgentLink(session, "pusher") as link:
            run_world(PusherWorld(), link, steps=steps, seed=seed, run="bus")
        assert service.wait_idle(CEILING_S)
    logged = [s.event for s in recorder.read()]
    on_bus = [(e.t, e.a, e.mode) for e in logged if isinstance(e, ActionEvent)]
    world = PusherWorld()
    memory = EventLog(keep=True)
    agent = make_agent(memory, world, run="inproc", seed=seed, histories=(1, 2, 3))
    train_pusher(steps, seed, world=world, agent=agent)
    in_process = [(e.t, e.a, e.mode) for e in memory.events if isinstance(e, ActionEvent)]
    assert len(in_process) == steps and on_bus[:steps] == in_process
    assert len({a for _t, a, _m in in_process}) > 3  # not a trivial agreement


def test_a_late_action_of_another_one_step_episode_is_skipped(session: zenoh.Session) -> None:
    run = RunEvent(
        run="one", agent="ep1", world="w", n_actions=4, n_sensors=2, histories=(1,), seed=1
    )
    with (
        SMCService(session, InMemoryRecorder(), service_id="late") as service,
        AgentLink(session, "ep1", timeout=0.5) as link,
    ):
        link.wait_for_service(CEILING_S)
        link.start(run)
        first = link.observe(ObsEvent(run="one", agent="ep1", t=0, s=0))
        link.observe(ObsEvent(run="one", agent="ep1", t=1, s=1))  # a one-step episode
        assert first.episode == 1
        # the answer to a retry of episode 1's obs(0) arrives late, just before episode 2's
        session.put(protocol.key("ep1", "action"), protocol.encode_event(first))
        second = link.observe(ObsEvent(run="one", agent="ep1", t=0, s=1))
        assert second.episode == 2 and second.t == 0
        assert service.wait_idle(CEILING_S)
        st = service.fold.state("one", "ep1")
        assert st.episode == 2 and st.last_action == (0, second.a)
    # and in a log: an action of an earlier episode is a duplicate, not this one's answer
    from sct_model.fold import Fold

    fold = Fold()
    for event in (run, ObsEvent(run="one", agent="ep1", t=0, s=0), first):
        fold.apply(event)
    fold.apply(ObsEvent(run="one", agent="ep1", t=1, s=1))
    fold.apply(ObsEvent(run="one", agent="ep1", t=0, s=1))
    assert fold.apply(first) is False  # recognised as the late duplicate it is
    assert fold.state("one", "ep1").last_action is None
