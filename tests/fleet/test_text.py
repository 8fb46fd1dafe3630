"""Text that PostgreSQL cannot hold stops no shard: NUL in a run id, an agent id or a label is
refused when the message is decoded (counted as ``bad-text``); and should such an event reach
the store anyway, the store's refusal refuses that one event and the service goes on."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from sct_model import Fold
from sct_model import events as events_module
from sct_model.events import ObjectEvent, ObsEvent, RunEvent, event_to_dict
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.ownership import AdvisoryLocks
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.toy import ToyWorld

RUN = RunEvent(run="t", agent="txt", world="toy", n_actions=3, n_sensors=4, histories=(1,), seed=1)


@pytest.fixture
def shard(pg_url: str) -> Iterator[tuple[zenoh.Session, SMCService, SqlLog]]:
    with open_session(BusSettings()) as session, SqlLog.open(pg_url) as log:
        svc = SMCService(
            session, log, Fold(), service_id="text", ownership=AdvisoryLocks(log, "text")
        ).start()
        try:
            yield session, svc, log
        finally:
            svc.stop()


def serves(session: zenoh.Session, svc: SMCService, pg_url: str, agent: str) -> None:
    with AgentLink(session, agent, spin_s=0) as link:
        report = run_world(ToyWorld(), link, steps=30, seed=2)
    assert report.steps == 30 and report.ended and svc.failed is None
    verified = replay(pg_url, verify=True, use_snapshots=False, progress=False).fold
    assert verified.verify_stats()["share"] == 1.0


def test_nul_in_ids_and_labels_is_refused_at_decoding_and_stops_nothing(
    shard: tuple[zenoh.Session, SMCService, SqlLog], pg_url: str
) -> None:
    session, svc, log = shard
    run = event_to_dict(RUN)
    obs = event_to_dict(ObsEvent(run="t", agent="txt", t=0, s=0))
    label = event_to_dict(ObjectEvent(run="t", agent="txt", t=0, label="can"))
    session.put("sct/txt/run", protocol.encode(run))
    assert svc.wait_idle(10)
    for key, message in (
        ("sct/txt/run", {**run, "run": "x\x00y"}),  # the three variants, and more
        ("sct/txt/run", {**run, "agent": "txt\x00"}),
        ("sct/txt/object", {**label, "label": "can\x00"}),
        ("sct/txt/obs", {**obs, "object": "can\x00"}),
        ("sct/txt/run", {**run, "world": "toy\x00", "run": "u"}),
    ):
        session.put(key, protocol.encode(message))
    assert svc.wait_idle(10)
    assert svc.failed is None
    assert svc.state()["rejected"]["bad-text"]["count"] == 5
    assert [s.event.kind for s in log.read()] == ["run"]
    serves(session, svc, pg_url, "after-nul")


def test_an_event_the_store_refuses_is_refused_alone_and_the_run_goes_on(
    shard: tuple[zenoh.Session, SMCService, SqlLog],
    pg_url: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the text check off, a NUL label reaches PostgreSQL, which refuses it (a
    DataError): that message is refused (``unstorable``), the agent is folded afresh from the
    log, its retried observation is answered, and the run completes with a log that folds."""
    session, svc, _log = shard
    monkeypatch.setattr(events_module, "check_text", lambda *_args: None)
    events_module._GOOD_TEXT.clear()
    with AgentLink(session, "poisoned", timeout=0.3, spin_s=0) as link:

        def bad_label(t: int, _info: object) -> None:
            if t in (10, 20):
                link.place(t, f"can{t}\x00")

        report = run_world(ToyWorld(), link, steps=40, seed=3, on_step=bad_label)
    assert report.steps == 40 and report.ended
    assert svc.failed is None
    assert svc.state()["rejected"]["unstorable"]["count"] >= 2
    monkeypatch.undo()
    result = replay(pg_url, verify=True, use_snapshots=False, strict=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0
    assert result.fold.agents[(report.run, "poisoned")].model.total_steps == 40
    serves(session, svc, pg_url, "after-refusal")
