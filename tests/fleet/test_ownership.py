"""Agent ownership: one service answers an agent; another takes it over from the shared log
when the owner goes; on SQLite a second service on one file is refused."""

from __future__ import annotations

import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh

from sct_model import Fold
from sct_model.events import ObsEvent, RunEvent
from sensorimotor.cli.log import info_main
from sensorimotor.cli.monitor.render import _title as agent_title
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.services import claims as claims_module
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.limits import DEFAULT_LIMITS
from sensorimotor.services.link import AgentLink
from sensorimotor.services.ownership import AdvisoryLocks, FileLock, lock_key, owners
from sensorimotor.services.service import SMCService
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.replay import replay
from tests.fleet import procs
from tests.ports import free_port
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until


def models(fold: Fold) -> list[dict[str, object]]:
    return [{k: v for k, v in a.items() if k != "belief"} for a in fold.summary()["agents"]]


def shard(session: zenoh.Session, log: SqlLog, sid: str) -> SMCService:
    return SMCService(
        session, log, Fold(), service_id=sid, ownership=AdvisoryLocks(log, sid)
    ).start()


def test_one_owner_answers_and_another_takes_over(pg_url: str) -> None:
    with (
        open_session(BusSettings()) as session,
        SqlLog.open(pg_url) as log_a,
        SqlLog.open(pg_url) as log_b,
        SqlLog.open(pg_url) as reader,
    ):
        a = shard(session, log_a, "a")
        try:
            with AgentLink(session, "r1", spin_s=0) as link:
                run_world(ToyWorld(), link, steps=60, seed=3, run="own")
            assert a.wait_idle(CEILING_S)
            b = shard(session, log_b, "b")
            try:
                assert owners(reader, ["r1", "r2"]) == {"r1": "a", "r2": None}
                # whichever takes r2 first owns it; only that one answers it
                with AgentLink(session, "r2", spin_s=0) as link:
                    run_world(ToyWorld(), link, steps=60, seed=4, run="own")
                assert a.wait_idle(CEILING_S) and b.wait_idle(CEILING_S)
                owner = owners(reader, ["r2"])["r2"]
                assert owner in ("a", "b")
                other = b if owner == "a" else a
                # the other one heard every message of r2 and took nothing of it
                assert other.stats.foreign >= 60  # 60 observations, the run, rewards, the end
                assert other.stats.taken == (1 if other is a else 0)
                # a non-owner does not answer a state query of the agent
                assert not b.answers("r1")
                assert all(s["service"] == "a" for s in _states(session, "r1"))
                # mid-run, r3's owner goes: it stops answering at once, and its connection
                # ends (PostgreSQL lets the lock go) only once the robot has retried the step
                # it did not answer, as a dying process's connection ends a moment later.
                # (Closing it at once left the retry to timing: a survivor that heard the
                # next observation after the lock was free answered it in time.)
                logs = {"a": log_a, "b": log_b}
                gone: list[str] = []
                ends: list[threading.Thread] = []

                def connection_ends(victim: str, link: AgentLink) -> None:
                    try:  # while the gone owner holds r3's lock nobody answers r3
                        wait_until(lambda: link.resent >= 1, "the robot retried a step")
                    finally:
                        logs[victim].close()

                def owner_goes(t: int, _info: object) -> None:
                    if t == 40:
                        victim = owners(reader, ["r3"])["r3"]
                        assert victim in logs
                        (a if victim == "a" else b).stop()
                        gone.append(victim)
                        ends.append(threading.Thread(target=connection_ends, args=(victim, link)))
                        ends[-1].start()

                with AgentLink(session, "r3", timeout=0.3, spin_s=0) as link:
                    report = run_world(
                        ToyWorld(), link, steps=90, seed=5, run="own", on_step=owner_goes
                    )
                for end in ends:
                    end.join(CEILING_S)
                assert report.steps == 90 and report.ended and gone
                assert report.retries >= 1  # the step the owner did not answer, retried
                survivor = b if gone[0] == "a" else a
                assert survivor.wait_idle(CEILING_S)
                assert owners(reader, ["r3"]) == {"r3": survivor.id}
                # sct log info names the owners (and its per-agent rates stay)
                info = {a["agent"]: a for a in info_main(pg_url)["agents"]}
                assert info["r3"]["owner"] == survivor.id and info["r3"]["steps_per_s"]
                # the monitor shows every agent of every shard with its owner
                monitor = MonitorState()
                for reply in _states(session, "*"):
                    monitor.ingest_state(reply, 1.0)
                assert monitor.agents["r3"].owner == survivor.id
                assert f"owner {survivor.id}" in agent_title(monitor.agents["r3"]).plain
                assert survivor.stats.taken >= 1
                shared = {m["agent"]: m for m in models(replay(pg_url, progress=False).fold)}
            finally:
                b.stop()
        finally:
            a.stop()
    # the same steps on one service, never interrupted
    with (
        open_session(BusSettings()) as session,
        SMCService(session, InMemoryRecorder()) as svc,
    ):
        for agent, seed, steps in (("r1", 3, 60), ("r2", 4, 60), ("r3", 5, 90)):
            with AgentLink(session, agent, spin_s=0) as link:
                run_world(ToyWorld(), link, steps=steps, seed=seed, run="own")
        assert svc.wait_idle(CEILING_S)
        alone = {m["agent"]: m for m in models(replay(svc.recorder, progress=False).fold)}
    assert shared == alone


def _states(session: zenoh.Session, agent: str) -> list[dict[str, object]]:
    replies = session.get(protocol.key(agent, "state"), timeout=1.0)
    return [protocol.decode(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def test_lock_keys_differ_by_schema_and_agent() -> None:
    keys = {lock_key(s, a) for s in ("public", "other") for a in ("r1", "r2")}
    assert len(keys) == 4
    assert all(-(2**63) <= k < 2**63 for k in keys)


def test_advisory_locks_need_postgresql(tmp_path: Path) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log, pytest.raises(LogError, match="PostgreSQL"):
        AdvisoryLocks(log, "x")


def test_one_service_per_sqlite_file(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    with FileLock(db, "first"), pytest.raises(LogError, match="served by service first"):
        FileLock(db, "second")
    with FileLock(db, "third"):  # let go: the next one may serve it
        pass


def test_second_sct_serve_on_a_sqlite_file_gets_a_clear_error(tmp_path: Path) -> None:
    db = str(tmp_path / "log.db")
    port = free_port()
    serve = [*procs.SCT, "serve", "--db", db, "--snapshot-every", "0"]
    with (tmp_path / "first.log").open("wb") as err:
        first = subprocess.Popen(
            [*serve, "--id", "one", "--listen", f"tcp/127.0.0.1:{port}"], stderr=err
        )
    try:
        wait_until(  # its "up:" line
            lambda: b"up:" in (tmp_path / "first.log").read_bytes() or first.poll() is not None,
            "the first `sct serve` up",
            every=0.1,
        )
        assert first.poll() is None, (tmp_path / "first.log").read_text()
        second = subprocess.run(
            [*serve, "--id", "two", "--listen", f"tcp/127.0.0.1:{free_port()}"],
            capture_output=True,
            text=True,
            timeout=CEILING_S,
        )
        assert second.returncode == 2
        assert second.stderr.strip().splitlines()[-1] == (
            f"sct serve: error: the log {db} is already served by service one (pid "
            f"{first.pid}); one service per SQLite file (stop that one, or put the log on "
            "PostgreSQL to run several services)"
        )
    finally:
        first.kill()
        first.wait(CEILING_S)


def test_a_run_whose_owner_and_robot_are_gone_is_ended_by_another_shard(
    pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(claims_module, "ORPHAN_SCAN_S", 0.1)
    quick = replace(DEFAULT_LIMITS, abandon_after_s=1.0)
    with (
        open_session(BusSettings()) as session,
        SqlLog.open(pg_url) as log_a,
        SqlLog.open(pg_url) as log_b,
        SqlLog.open(pg_url) as reader,
    ):
        a = shard(session, log_a, "a")  # abandons after a day: the run stays open while a lives
        b = SMCService(
            session,
            log_b,
            Fold(),
            service_id="b",
            limits=quick,
            ownership=AdvisoryLocks(log_b, "b"),
        )
        # b starts once a owns the robot, so that a is the one that takes it
        with AgentLink(session, "r1", spin_s=0) as link:
            link.wait_for_service(CEILING_S)
            link.start(
                RunEvent(
                    run="orphan",
                    agent="r1",
                    world="toy",
                    n_actions=3,
                    n_sensors=4,
                    histories=(1, 2),
                    seed=0,
                )
            )
            for t in range(10):
                link.observe(ObsEvent(run="orphan", agent="r1", t=t, s=t % 4))
        assert a.wait_idle(CEILING_S)
        b.start()
        try:
            assert owners(reader, ["r1"]) == {"r1": "a"}
            time.sleep(2.0)  # silent for longer than b's abandon time, but a owns it (no signal)
            assert not replay(reader, progress=False).fold.agents[("orphan", "r1")].ended
            assert b.stats.abandoned == 0
            a.stop()  # the owner goes, and the robot is gone too
            log_a.close()
            # the signal is the end in the log (b counts the run abandoned before its
            # commit of the end returns)
            wait_until(
                lambda: replay(reader, progress=False).fold.agents[("orphan", "r1")].ended,
                "b ended the orphaned run in the log",
                every=0.05,
            )
            assert b.stats.abandoned == 1
            assert owners(reader, ["r1"]) == {"r1": "b"}
        finally:
            b.stop()
            a.stop()
