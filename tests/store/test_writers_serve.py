"""Two writers, one truth, with a real ``sct serve`` (issue 24, measured cases 1 and 3): a
second writer (as ``sct demo --db``, an experiment or the recorder API would) appends to the
database a running serve writes, on SQLite and on PostgreSQL.  The serve names the positions
it expects at every append (services/commit.py), so it notices the other writer's rows at its
next append: a row of a stream it does not write is folded (on a shard: left to the shard
that owns its agent); a row in a run it serves moves that run under it, and its message is
refused (counted as ``conflict``) and the agent folded afresh from the log; never both stored
and ignored.  The log then folds strictly, ``sct log info --check`` finds nothing, and a
replay from the serve's snapshots is the strict replay from the start."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import EndEvent, Event, ObsEvent
from sct_model.fold import Fold
from sensorimotor.cli.log import info_main
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.checked import CheckedLog
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.ports import free_endpoint
from tests.services.toy import ToyWorld
from tests.serving import serving as serve_in_thread
from tests.store.test_writers import start, steps
from tests.waiting import CEILING_S, wait_until

ROBOT = "robot"


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return str(tmp_path / "log.db")
    return str(request.getfixturevalue("pg_url"))


@contextlib.contextmanager
def serving(db: str) -> Iterator[tuple[SMCService, str]]:
    """A running serve of ``db`` (snapshots every 40 events), and its endpoint."""
    settings = ServeSettings(db=db, bus=BusSettings(listen=(free_endpoint(),)), snapshot_every=40)
    with serve_in_thread(settings) as up:
        yield up


@pytest.fixture
def served(db: str) -> Iterator[tuple[SMCService, str]]:
    with serving(db) as up:
        yield up


def agents_of(summary: dict[str, Any], agent: str) -> list[dict[str, Any]]:
    keep = ("run", "agent", "t", "steps", "episodes", "rewards", "penalties", "ended")
    runs = [{k: a[k] for k in keep} for a in summary["agents"] if a["agent"] == agent]
    return sorted(runs, key=lambda a: a["run"])  # a state reply lists the running run first


def demo_writer(db: str, events: list[Event]) -> None:
    """What `sct demo --db` does beside a serve: its own fold, appends in the discipline."""
    with SqlLog.open(db) as log:
        result = replay(log, progress=False)
        result.fold.apply_all(events)
        FoldWriter(log, seen=result.last_seq).append(events)


def test_a_serve_folds_or_refuses_what_a_second_writer_stores(
    db: str, served: tuple[SMCService, str]
) -> None:
    svc, endpoint = served
    shard = svc.committer.follow_others is False
    with (
        open_session(BusSettings(connect=(endpoint,))) as session,
        AgentLink(session, ROBOT, give_up_after=CEILING_S) as link,
    ):
        link.wait_for_service(CEILING_S)
        assert run_world(ToyWorld(), link, steps=20, seed=3, run="first").steps == 20
        # a second writer: a run of its own (as `sct demo --db` writes one)
        demo_writer(db, [start("demo", "d"), *steps("demo", 0, 30, agent="d")])
        link.start(start("live", ROBOT))
        for t in range(10):
            link.observe(ObsEvent(run="live", agent=ROBOT, t=t, s=t % 4))
        assert svc.wait_idle(CEILING_S)
        if not shard:  # the serve folded the demo's rows at its next append
            wait_until(lambda: svc.fold.knows("demo", "d"), "the serve folds the demo run")
            assert svc.fold.position("demo", "d").t == 30
            assert svc.committer.others_folded == 62
        else:  # another agent: a shard leaves it to the shard that takes it
            assert not svc.fold.knows("demo", "d")
        # the second writer continues the run the serve serves: it ends it under the serve
        t = svc.fold.position("live", ROBOT).t
        with SqlLog.open(db) as other:
            CheckedLog(other).append([EndEvent(run="live", agent=ROBOT)])
        obs = ObsEvent(run="live", agent=ROBOT, t=t + 1, s=1)
        link.publish(obs)

        def refused() -> bool:
            return "conflict" in svc.state()["rejected"]

        wait_until(refused, lambda: f"the serve refuses the moved run: {svc.state()['rejected']}")
        assert svc.committer.conflicts == 1
        assert svc.wait_idle(CEILING_S)
        # the agent is folded afresh from the log at the next message (or snapshot)
        link.publish(obs)

        def folded_end() -> bool:  # an ended run leaves memory (services/gone.py)
            if svc.fold.knows("live", ROBOT):
                return svc.fold.position("live", ROBOT).ended
            gone = svc.host.gone.get("live", ROBOT)
            return gone is not None and gone.ended

        wait_until(folded_end, "the serve folds the other writer's end")
        reply = svc.state(ROBOT)
    with SqlLog.open(db) as log:
        strict = replay(log, strict=True, use_snapshots=False, progress=False).fold
        assert strict.position("live", ROBOT).ended
        assert strict.position("live", ROBOT).t == t  # the refused obs is not in the log
        assert agents_of(reply, ROBOT) == agents_of(strict.summary(), ROBOT)
        if not shard:
            assert agents_of(svc.state("d"), "d") == agents_of(strict.summary(), "d")


def test_the_log_a_serve_shared_folds_and_its_snapshots_hide_nothing(db: str) -> None:
    """Measured case 3: the serve tagged its snapshot with the log's last seq, which
    covered rows of another writer in a run its fold held: a plain replay, and a restart,
    lost them.  Here the demo's run is in the log before the serve starts (so in its fold),
    and the demo goes on beside it, before and after the serve's snapshots."""
    demo_writer(db, [start("demo", "d"), *steps("demo", 0, 10, agent="d")])
    with serving(db) as (svc, endpoint):
        with (
            open_session(BusSettings(connect=(endpoint,))) as session,
            AgentLink(session, ROBOT, give_up_after=CEILING_S) as link,
        ):
            link.wait_for_service(CEILING_S)
            run_world(ToyWorld(), link, steps=30, seed=4, run="first")
            demo_writer(db, steps("demo", 10, 30, agent="d")[1:])
            svc.take_snapshot()  # before the serve appended after them
            run_world(ToyWorld(), link, steps=30, seed=4, run="second")
            assert svc.wait_idle(CEILING_S)
            svc.take_snapshot()
            demo_writer(db, steps("demo", 30, 40, agent="d")[1:])  # after the snapshot
            svc.take_snapshot()
        if svc.committer.follow_others:
            assert svc.fold.position("demo", "d").t == 30  # folded at its appends
        svc.stop()  # what the serve's stop does: its last snapshot
        check(db)
    check(db)


def check(db: str) -> None:
    """The log folds strictly, `sct log info --check` names nothing, and a replay from the
    latest snapshot is the strict replay."""
    info = info_main(db, check=True)
    assert info["refused"] == []
    assert info["integrity_check"] in ("ok", "n/a")
    with SqlLog.open(db) as log:
        strict = replay(log, strict=True, use_snapshots=False, progress=False)
        assert strict.fold.position("demo", "d").t == 40
        snapped = replay(log, progress=False)
        if log.dialect != "postgresql":  # a shard snapshots each agent alone
            assert snapped.snapshot_seq
        assert agents_of(snapped.fold.summary(), "d") == agents_of(strict.fold.summary(), "d")
        assert by_stream(snapped.fold) == by_stream(strict.fold)
        for agent in (ROBOT, "d"):
            one = replay(log, agent=agent, progress=False).fold
            alone = Fold()
            alone.agents.update({k: s for k, s in strict.fold.agents.items() if k[1] == agent})
            assert by_stream(one) == by_stream(alone)


def by_stream(fold: Fold) -> dict[tuple[str, str], dict[str, Any]]:
    return {(a["run"], a["agent"]): a for a in fold.summary()["agents"]}


def test_sct_demo_db_beside_a_serve_is_folded_by_it(tmp_path: Path) -> None:
    """Measured case 3's other writer: `sct demo --db` on the file a serve writes.  Both
    append under the discipline; the serve folds the demo's run at its next append, the
    demo's snapshot covers only what it folded, and the log folds strictly."""
    from rich.console import Console

    from sensorimotor.cli.demo import main as demo

    db = str(tmp_path / "log.db")
    with serving(db) as (svc, endpoint):
        with (
            open_session(BusSettings(connect=(endpoint,))) as session,
            AgentLink(session, ROBOT, give_up_after=CEILING_S) as link,
        ):
            link.wait_for_service(CEILING_S)
            run_world(ToyWorld(), link, steps=20, seed=4, run="first")
            summary = demo(steps=150, seed=2, db=db, console=Console(file=io.StringIO()))
            run_world(ToyWorld(), link, steps=20, seed=4, run="second")
            assert svc.wait_idle(CEILING_S)
        run = str(summary["run"])
        assert svc.fold.position(run, "pusher").t == 150  # the serve folded the demo's run
        assert svc.committer.conflicts == 0
        svc.stop()
    with SqlLog.open(db) as log:
        strict = replay(log, strict=True, use_snapshots=False, progress=False).fold
        snapped = replay(log, progress=False)
        assert snapped.snapshot_seq
        assert by_stream(snapped.fold) == by_stream(strict)
        assert strict.position(run, "pusher").t == 150
    assert info_main(db, check=True)["refused"] == []
