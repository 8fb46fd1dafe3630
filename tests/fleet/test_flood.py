"""A flood of garbage keys leaves a shard up, answering its real robot, and its advisory
locks in PostgreSQL's lock table at its bound (counted in pg_locks): a shard claims an agent
only for a message that decodes and is admitted, lets go of agents it only looked at, and
holds at most ``max_live_agents``.

20,000 keys here, put from the service's own session (for time); 100,000 (issue 24's flood)
come from another process over TCP, as a flood would (opt-in: ``SCT_FLOOD_100K=1``, about a
minute; bench/bench_flood.py gives the figures).  100,000 from the service's own session hung
about one run in two before (py-spy showed every thread waiting): the put blocked in the
session while the inbound channel was full; the log thread, publishing an action on that
session with the log's connection held, waited behind it; and the worker, which drains the
channel, waited for the connection (to claim an agent) or for the log thread (to let one
go).  Now the log thread publishes with the connection let go and a claim of an agent with
nothing in flight is let go at once (services/commit.py)."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import uuid
from dataclasses import replace
from pathlib import Path

import pytest

from sct_model import Fold
from sct_model.events import ObsEvent, RunEvent, event_to_dict
from sensorimotor.services import protocol
from sensorimotor.services.bridge import BridgeReport, run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.limits import DEFAULT_LIMITS
from sensorimotor.services.link import AgentLink
from sensorimotor.services.ownership import APPLICATION, AdvisoryLocks
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until

KEYS = 20_000
BOUND = 40


def held_locks(log: SqlLog, service_id: str) -> int:
    """Advisory locks granted to the shard's database session, as the lock table has them."""
    with log.read_tx() as conn:
        return int(
            conn.exec_driver_sql(
                "SELECT count(*) FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
                "WHERE l.locktype = 'advisory' AND l.granted AND a.application_name = %(n)s",
                {"n": f"{APPLICATION}{service_id}"},
            ).scalar()
            or 0
        )


def garbage(i: int, rng: random.Random) -> tuple[str, bytes]:
    """Message i of the flood, on a key of its own: mostly bytes that decode to nothing,
    some observations of agents with no run, some run announcements."""
    agent = f"g{i}-{rng.getrandbits(32):08x}"
    kind = i % 40
    if kind == 0:  # a valid run: admitted, claimed while there is room
        run = RunEvent(
            run="flood", agent=agent, world="w", n_actions=2, n_sensors=2, histories=(1,), seed=i
        )
        return protocol.key(agent, "run"), protocol.encode(event_to_dict(run))
    if kind == 1:  # a valid observation of an agent that has no run: looked at, let go
        obs = ObsEvent(run="flood", agent=agent, t=0, s=0)
        return protocol.key(agent, "obs"), protocol.encode_event(obs)
    if kind == 2:  # text no store can hold
        bad = {**event_to_dict(ObsEvent(run="flood", agent=agent, t=0, s=0)), "run": "x\x00y"}
        return protocol.key(agent, "obs"), protocol.encode(bad)
    topic = rng.choice(protocol.INBOUND)
    return protocol.key(agent, topic), rng.randbytes(rng.randint(0, 40))


def test_a_flood_of_garbage_keys_leaves_the_shard_up_and_its_locks_at_its_bound(
    pg_url: str,
) -> None:
    limits = replace(DEFAULT_LIMITS, max_live_agents=BOUND)
    sid = f"flood-{uuid.uuid4().hex[:8]}"  # the lock table is the server's: count this one's
    with (
        open_session(BusSettings()) as session,
        SqlLog.open(pg_url) as log,
        SqlLog.open(pg_url) as reader,
    ):
        svc = SMCService(
            session,
            log,
            Fold(),
            service_id=sid,
            limits=limits,
            ownership=AdvisoryLocks(log, sid),
        ).start()
        try:
            reports: list[BridgeReport] = []
            half = threading.Event()

            def robot() -> None:  # a real robot, stepping all through the flood
                with AgentLink(session, "real", spin_s=0, give_up_after=60) as link:

                    def on_step(t: int, _info: object) -> None:
                        if t == 20:
                            half.set()

                    reports.append(run_world(ToyWorld(), link, steps=400, seed=9, on_step=on_step))

            stepping = threading.Thread(target=robot)
            stepping.start()
            assert half.wait(30)
            rng = random.Random(24)
            before = svc.stats.received
            for i in range(KEYS):
                session.put(*garbage(i, rng))
            # drained (a signal with the one ceiling, not a deadline passed in silence;
            # the robot's messages count too, and wait_idle covers what is left)
            wait_until(
                lambda: svc.stats.received >= before + KEYS,
                lambda: f"the shard handled the flood ({svc.stats.received - before} handled)",
            )
            assert svc.wait_idle(CEILING_S)
            assert svc.failed is None
            locks = held_locks(reader, sid)  # the robot and 39 flood runs
            assert locks == BOUND, f"{locks} locks; the shard holds {len(svc.host.held)} agents"
            stepping.join(120)
            assert reports and reports[0].steps == 400 and reports[0].ended
            rejected = svc.state()["rejected"]
            assert rejected["too-many-agents"]["count"] >= KEYS // 40 - BOUND
            assert rejected["bad-text"]["count"] == KEYS // 40
            assert rejected["no-run"]["count"] >= 1  # looked at, and let go
            assert held_locks(reader, sid) <= BOUND
        finally:
            svc.stop()
    result = replay(pg_url, verify=True, use_snapshots=False, progress=False).fold
    assert result.verify_stats()["share"] == 1.0
    assert result.agents[(reports[0].run, "real")].model.total_steps == 400


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.skipif(
    os.environ.get("SCT_FLOOD_100K") != "1", reason="opt-in (about a minute): SCT_FLOOD_100K=1"
)
def test_a_flood_of_100000_keys_from_another_process(pg_url: str, tmp_path: Path) -> None:
    """Issue 24, item 3: 100,000 garbage keys from another process over TCP leave the shard
    up, its locks at the bound all through (sampled from pg_locks), its robot answered."""
    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "flood.json"
    command = ["bench/bench_flood.py", "--keys", "100000", "--steps", "400", "--out", str(out)]
    done = subprocess.run(
        [sys.executable, *command],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["failed"] is None
    assert result["received"] >= 100_000
    assert result["peak_locks"] <= result["bound"] and result["locks_after"] <= result["bound"]
    assert result["robot_steps"] == 400 and result["robot_ended"]
    assert result["rejected"]["bad-text"] == 100_000 // 40
