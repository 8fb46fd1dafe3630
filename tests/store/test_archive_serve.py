"""The retention of a real ``sct serve`` (``retain_events``): the service archives its own log
from a thread of its own while robots run, the live rows stay bounded, and the log (archive
and database) folds to what the service holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.link import AgentLink
from sensorimotor.store.archive import verify_archive
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.ports import free_endpoint
from tests.services.toy import ToyWorld
from tests.serving import serving
from tests.waiting import CEILING_S, wait_until

KEEP = 40


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return str(tmp_path / "log.db")
    return str(request.getfixturevalue("pg_url"))


def live_rows(db: str) -> int:
    with SqlLog.open(db, create=False) as log, log.read_tx() as conn:
        return int(conn.exec_driver_sql("SELECT count(*) FROM sct_events").scalar() or 0)


def test_a_serve_with_retention_keeps_its_live_rows_bounded(db: str, tmp_path: Path) -> None:
    settings = ServeSettings(
        db=db,
        bus=BusSettings(listen=(free_endpoint(),)),
        snapshot_every=50,
        retain_events=KEEP,
        retain_every_s=0.05,
        archive_dir=None if "://" not in db else str(tmp_path / "archive"),
    )
    with (
        serving(settings) as (svc, endpoint),
        open_session(BusSettings(connect=(endpoint,))) as session,
        AgentLink(session, "robot", give_up_after=CEILING_S) as link,
    ):
        link.wait_for_service(CEILING_S)
        for n in range(3):
            assert run_world(ToyWorld(), link, steps=40, seed=n, run=f"r{n}").steps == 40
        assert svc.wait_idle(CEILING_S)
        # the retention's next pass leaves the latest KEEP events live
        wait_until(lambda: live_rows(db) <= KEEP, lambda: f"{live_rows(db)} live rows")
        served = svc.state("robot")
    with SqlLog.open(db, create=False) as log:
        assert verify_archive(log) == []
        whole = replay(log, use_snapshots=False, progress=False)
        assert log.last_seq() > 3 * 80  # most of it is archived
        mine = [a for a in served["agents"] if a["agent"] == "robot"]
        theirs = {a["run"]: a for a in whole.fold.summary()["agents"]}
        for agent in mine:
            assert theirs[agent["run"]]["steps"] == agent["steps"]
        strict = replay(log, strict=True, use_snapshots=False, progress=False)
        assert strict.fold.summary() == whole.fold.summary()
        verified = replay(log, verify=True, progress=False).fold.verify_stats()
        assert verified["decisions"] >= 120 and verified["matches"] == verified["decisions"]


def test_a_failing_retention_says_why_and_leaves_the_log_as_it_was(pg_url: str) -> None:
    """A PostgreSQL serve with retention but no archive folder: each pass fails with the
    reason (logged), the service is not stopped, the log keeps every event."""
    from sensorimotor.services.retention import Retainer
    from sensorimotor.store.archiving import Retention
    from tests.synthetic import walk_events

    with SqlLog.open(pg_url) as log:
        log.append(list(walk_events(50)))
        n = log.last_seq()
    with Retainer(pg_url, Retention(keep_events=10), every_s=3600) as retainer:
        wait_until(lambda: retainer.passes >= 1, "the first retention pass")
        assert retainer.error is not None and "--archive-dir" in retainer.error
    assert live_rows(pg_url) == n
