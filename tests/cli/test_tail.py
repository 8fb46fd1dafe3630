"""``sct tail``: events as JSON lines, from the bus or following a log, filtered."""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path

import pytest
import zenoh

from sct_model.events import ObsEvent, event_from_dict
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.eventfilter import EventFilter, parse_kinds
from sensorimotor.cli.main import main as sct
from sensorimotor.cli.tail import bus_events, log_events, main
from sensorimotor.services import protocol
from sensorimotor.store.log import SqlLog
from tests.synthetic import walk_events
from tests.waiting import CEILING_S, wait_until


@pytest.fixture
def walk_log(tmp_path: Path) -> Path:
    db = tmp_path / "walk.db"
    with SqlLog.open(str(db)) as log:
        log.append(list(walk_events(30, run="w1", agent="walker", seed=2)))
        log.append(list(walk_events(10, run="w2", agent="other", seed=3)))
    return db


def test_the_whole_log_as_lines_that_import_back(
    walk_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert sct(["tail", "--db", str(walk_log), "--since", "0", "--no-follow"]) == 0
    lines = capsys.readouterr().out.splitlines()
    with SqlLog.open(str(walk_log), create=False) as log:
        stored = [s.event for s in log.read()]
    assert [event_from_dict(json.loads(line)) for line in lines] == stored


def test_filters(walk_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["tail", "--db", str(walk_log), "--since", "0", "--no-follow"]
    assert sct([*argv, "--agent", "other", "--kind", "obs,reward"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows and {r["agent"] for r in rows} == {"other"}
    assert {r["kind"] for r in rows} <= {"obs", "reward"} and "obs" in {r["kind"] for r in rows}
    assert sct([*argv, "--run", "w1", "--count", "3"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 3
    with pytest.raises(UsageError, match="'bogus' not an event kind"):
        parse_kinds("obs,bogus")
    with pytest.raises(UsageError, match="'' not an event kind"):
        parse_kinds("obs,,reward")
    assert sct(["tail", "--kind", "obs,", "--db", str(walk_log)]) == 2
    assert sct(["tail", "--since", "3"]) == 2  # --since reads a log


def test_following_a_log_prints_what_is_appended(walk_log: Path) -> None:
    with SqlLog.open(str(walk_log), create=False) as log:
        start = log.last_seq()

    def append_later() -> None:
        time.sleep(0.5)
        with SqlLog.open(str(walk_log), create=False) as log:
            log.append(list(walk_events(5, run="w3", agent="late", seed=4)))

    writer = threading.Thread(target=append_later)
    writer.start()
    out = io.StringIO()
    # from ``start``: the reader sees the appended events however late it starts to read
    events = log_events(str(walk_log), EventFilter(agent="late"), since=start, duration=CEILING_S)
    n = main(events, out, count=3)
    writer.join()
    assert n == 3
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    assert {r["agent"] for r in rows} == {"late"} and rows[0]["kind"] == "run"
    with SqlLog.open(str(walk_log), create=False) as log:
        assert log.last_seq() > start


def test_from_the_bus_like_z_sub(session: zenoh.Session) -> None:
    malformed: list[str] = []
    events = bus_events(
        session,
        EventFilter(kinds=frozenset({"obs"})),
        duration=CEILING_S,
        on_malformed=malformed.append,
    )
    obs = ObsEvent(run="r", agent="a1", t=0, s=2)

    def publish() -> None:
        with session.declare_publisher(protocol.key("a1", "obs")) as pub:
            wait_until(lambda: pub.matching_status.matching, "the reader subscribes")
        session.put(protocol.key("a1", "obs"), b"\x01junk")
        for event in walk_events(3, run="r", agent="a1", seed=1):
            topic = protocol.KIND_TOPIC[event.kind]
            session.put(protocol.key("a1", topic), protocol.encode_event(event))
        session.put(protocol.key("a1", "obs"), protocol.encode_event(obs))

    sender = threading.Thread(target=publish)
    sender.start()
    out = io.StringIO()
    n = main(events, out, count=4)
    sender.join()
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    assert n == 4 and all(r["kind"] == "obs" for r in rows)
    assert malformed and "sct/a1/obs" in malformed[0]


def test_from_the_bus_it_shows_a_run_as_it_goes(session: zenoh.Session, tmp_path: Path) -> None:
    """Against a real service and adapter: the run, its observations and the service's
    actions go by (before, it listened on a key nothing publishes and printed nothing)."""
    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.link import AgentLink
    from sensorimotor.services.service import SMCService
    from tests.services.toy import ToyWorld

    events = bus_events(session, EventFilter(agent="toy"), duration=CEILING_S)
    out = io.StringIO()
    with (
        SqlLog.open(str(tmp_path / "t.db")) as log,
        SMCService(session, log),
        AgentLink(session, "toy", spin_s=0) as link,
    ):
        reader = threading.Thread(target=lambda: main(events, out, count=7))
        reader.start()
        report = run_world(ToyWorld(), link, steps=10, seed=1)
        reader.join(CEILING_S)
    kinds = [json.loads(line)["kind"] for line in out.getvalue().splitlines()]
    assert report.steps == 10
    assert {"run", "obs", "action"} <= set(kinds) and len(kinds) == 7  # keys: no order across
