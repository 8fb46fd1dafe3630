"""Service and adapter as separate processes over TCP loopback: restart, shutdown, auth."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sct_model import Fold
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.replay import replay
from tests.services import procs
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until

SPAWN = mp.get_context("spawn")  # a forked child that opens a zenoh session hangs


def summary_of(fold: Fold) -> list[dict[str, object]]:
    return [{k: v for k, v in a.items() if k != "belief"} for a in fold.summary()["agents"]]


def test_service_and_adapter_in_two_processes(tmp_path: Path, endpoint: str) -> None:
    db = str(tmp_path / "log.db")
    out = tmp_path / "report.txt"
    service = SPAWN.Process(target=procs.serve, args=(db, endpoint))
    adapter = SPAWN.Process(target=procs.adapt, args=(endpoint, 300, 5, str(out)))
    service.start()
    try:
        adapter.start()
        adapter.join(CEILING_S)
        assert adapter.exitcode == 0
    finally:
        if adapter.is_alive():
            adapter.kill()
        assert service.pid is not None
        os.kill(service.pid, signal.SIGTERM)
        service.join(CEILING_S)
    assert service.exitcode == 0  # a graceful stop
    steps, rewards = map(int, out.read_text().split())
    assert steps == 300
    result = replay(db, verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0
    st = result.fold.state("two-procs", "spawned")
    assert st.rewards == rewards and st.model.total_steps == 300 and st.ended
    with SqlLog.open(db, create=False) as log:
        from sensorimotor.store.snapshots import list_snapshots, scope_of

        # the run ended and left memory: the fold is not all of the log, so the graceful stop
        # writes no full snapshot (a restart folds lazily, services/start.py)
        assert not [s for s in list_snapshots(log) if s.scope == scope_of()]


def test_killed_and_restarted_service_continues_exactly(tmp_path: Path, endpoint: str) -> None:
    steps, seed = 400, 9
    # the uninterrupted run, in one process
    uninterrupted = InMemoryRecorder()
    with (
        open_session(BusSettings()) as session,
        SMCService(session, uninterrupted) as svc,
        AgentLink(session, "k") as link,
    ):
        run_world(ToyWorld(), link, steps=steps, seed=seed, run="kill")
        assert svc.wait_idle(CEILING_S)
    # (the ended run left the service's memory: its log is folded)
    expected = summary_of(replay(uninterrupted, progress=False).fold)
    # the same run against a service that is SIGKILLed twice and restarted
    db = str(tmp_path / "log.db")
    cmd = [
        sys.executable,
        "-m",
        "sensorimotor.cli.main",
        "serve",
        "--db",
        db,
        "--listen",
        endpoint,
        "--snapshot-every",
        "150",
        "--spin-ms",
        "0.5",
        "--log-level",
        "warning",
    ]
    proc = subprocess.Popen(cmd)
    kills = 0

    def kill_and_restart(t: int, _info: dict[str, object]) -> None:
        nonlocal proc, kills
        if t in (120, 290):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
            proc = subprocess.Popen(cmd)

    try:
        with (
            open_session(BusSettings(connect=(endpoint,))) as session,
            AgentLink(session, "k", timeout=0.5, retries=int(CEILING_S / 0.5)) as link,
        ):
            link.wait_for_service(CEILING_S)  # the service process is up
            report = run_world(
                ToyWorld(), link, steps=steps, seed=seed, run="kill", on_step=kill_and_restart
            )
        assert report.ended
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(CEILING_S) == 0
    assert kills == 2
    result = replay(db, verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0
    got = summary_of(result.fold)
    assert got == expected


def test_a_peer_with_the_wrong_password_is_refused(tmp_path: Path, endpoint: str) -> None:
    users = tmp_path / "users.txt"
    users.write_text("robot:secret\n")

    def auth(user: str, password: str, dictionary: bool) -> dict[str, object]:
        conf: dict[str, object] = {
            "transport/auth/usrpwd/user": user,
            "transport/auth/usrpwd/password": password,
        }
        if dictionary:
            conf["transport/auth/usrpwd/dictionary_file"] = str(users)
        return conf

    server = BusSettings(listen=(endpoint,), overrides=auth("robot", "secret", True))
    with open_session(server) as s_session, SMCService(s_session, InMemoryRecorder()):
        for password, accepted in (("wrong", False), ("secret", True)):
            client = BusSettings(connect=(endpoint,), overrides=auth("robot", password, False))
            with open_session(client) as c_session, AgentLink(c_session, "auth") as link:
                if accepted:
                    link.wait_for_service(CEILING_S)
                    assert run_world(ToyWorld(), link, steps=5, seed=1).steps == 5
                else:
                    with pytest.raises(Exception, match="no SMC service"):
                        link.wait_for_service(1.5)


def test_an_adapter_killed_and_restarted_with_its_run_continues_it(
    tmp_path: Path, endpoint: str
) -> None:
    """Three processes: a service; an adapter SIGKILLed mid-run (its run left open); a new
    adapter with the same --run, which goes on with the service's next episode, so that every
    action carries the episode of the observation it answers and the log verifies."""
    from sct_model.events import ActionEvent, ObsEvent

    db = str(tmp_path / "again.db")
    service = SPAWN.Process(target=procs.serve, args=(db, endpoint))
    first = SPAWN.Process(
        target=procs.adapt_run, args=(endpoint, 100_000, "same", str(tmp_path / "1.txt"))
    )
    second = SPAWN.Process(
        target=procs.adapt_run, args=(endpoint, 50, "same", str(tmp_path / "2.txt"))
    )
    service.start()
    try:
        first.start()

        def seen() -> int:
            try:
                with SqlLog.open(db, create=False) as log:
                    return log.last_seq()
            except LogError:  # the service has not made it yet
                return 0

        wait_until(
            lambda: seen() >= 200 or not first.is_alive(),
            "200 events of the first adapter in the log",
            every=0.2,
        )
        assert seen() >= 200 and first.pid is not None
        os.kill(first.pid, signal.SIGKILL)
        first.join(CEILING_S)
        second.start()
        second.join(CEILING_S)
        assert second.exitcode == 0
    finally:
        for proc in (first, second):
            if proc.pid is not None and proc.is_alive():
                proc.kill()
        assert service.pid is not None
        os.kill(service.pid, signal.SIGTERM)
        service.join(CEILING_S)
    steps, continued_from, ended = map(int, (tmp_path / "2.txt").read_text().split())
    assert (steps, continued_from, ended) == (50, 1, 1)
    with SqlLog.open(db, create=False) as log:
        stored = list(log.read())
    obs_episode: dict[int, int] = {}
    episode = 0
    for s in stored:  # the episode of each obs, counted as the fold counts them
        e = s.event
        if isinstance(e, ObsEvent):
            if e.t == 0:
                episode += 1
            obs_episode[e.t] = episode
        elif isinstance(e, ActionEvent):
            assert e.episode == obs_episode[e.t], s.seq
    assert episode == 2
    result = replay(db, verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0 and not result.skipped
    st = result.fold.state("same", "again")
    assert st.model.episodes == 2 and st.ended
