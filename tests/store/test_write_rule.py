"""The log only holds what the fold takes: every writer goes through the fold's rule, and a
log broken before (or by raw SQL) is skipped with a warning, never a reason not to start."""

from __future__ import annotations

import io
import json
import random
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, ObsEvent, RewardEvent, RunEvent
from sensorimotor.cli.log import import_main, info_main
from sensorimotor.cli.replay import main as replay_main
from sensorimotor.services.service import SMCService
from sensorimotor.store.checked import CheckedLog, Refused
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import export_jsonl, import_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder
from sensorimotor.store.replay import replay
from tests.services.test_service_edges import Session
from tests.synthetic import decided_events

V = {"run": "r", "agent": "v"}


def ten_messages(svc: SMCService) -> None:
    """The issue's sequence: a run, obs t=0 six times with s = 0,1,2,3,0,1, obs t=1..3."""
    send_v(svc, "run", RunEvent(**V, world="w", n_actions=4, n_sensors=5, histories=(1,), seed=0))
    for s in (0, 1, 2, 3, 0, 1):
        send_v(svc, "obs", ObsEvent(**V, t=0, s=s))
    for t in (1, 2, 3):
        send_v(svc, "obs", ObsEvent(**V, t=t, s=t))


def send_v(svc: SMCService, topic: str, event: object) -> None:
    from sensorimotor.services import protocol

    svc.handle(f"sct/v/{topic}", protocol.encode_event(event))  # type: ignore[arg-type]


def test_the_ten_message_sequence_leaves_a_log_that_folds_and_a_service_that_starts(
    tmp_path: Path,
) -> None:
    db = str(tmp_path / "log.db")
    with SqlLog.open(db) as log:
        svc = SMCService(Session(), log)  # type: ignore[arg-type]
        ten_messages(svc)
        live = svc.fold.summary()
        assert svc.stats.actions == 9 and svc.stats.rejected == 0
    # the service is killed here (no stop, no snapshot); the log folds, strictly
    with SqlLog.open(db, create=False) as log:
        result = replay(log, strict=True, verify=True, use_snapshots=False)
        assert result.fold.summary() == live
        assert result.fold.verify_stats()["share"] == 1.0
        assert result.fold.agents[("r", "v")].episode == 6
        restarted = SMCService(Session(), log, replay(log).fold)  # type: ignore[arg-type]
        send_v(restarted, "obs", ObsEvent(**V, t=3, s=3))  # the adapter retries
        assert restarted.stats.retries == 1 and restarted.stats.rejected == 0
    report = replay_main(db, verify=True, histories=(1, 2, 3))
    assert report["determinism"]["share"] == 1.0 and "skipped" not in report
    assert info_main(db, check=True)["refused"] == []


def exported(tmp_path: Path, steps: int = 120) -> tuple[str, list[str]]:
    """A log written as the service writes it, and its export's lines."""
    db = str(tmp_path / "source.db")
    with SqlLog.open(db) as log:
        log.append(decided_events(steps, episode=30))
        out = io.StringIO()
        export_jsonl(log, out)
    return db, out.getvalue().splitlines(keepends=True)


def test_a_swapped_export_is_refused_naming_its_line_and_stores_nothing(tmp_path: Path) -> None:
    _db, lines = exported(tmp_path)
    i = next(k for k, line in enumerate(lines) if '"kind":"action"' in line and k > 10)
    swapped = [*lines[: i - 1], lines[i], lines[i - 1], *lines[i + 1 :]]  # action before its obs
    path = tmp_path / "swapped.jsonl"
    path.write_text("".join(swapped))
    target = tmp_path / "target.db"
    with pytest.raises(LogError, match=rf"swapped.jsonl:{i}: action event refused: .*follow"):
        import_main(str(target), str(path))
    assert not target.exists()  # refused before the log was created


def test_a_shuffled_export_into_a_healthy_log_changes_nothing(tmp_path: Path) -> None:
    db, lines = exported(tmp_path)
    shuffled = lines[:1] + random.Random(3).sample(lines[1:], len(lines) - 1)
    path = tmp_path / "shuffled.jsonl"
    path.write_text("".join(shuffled))
    with SqlLog.open(db, create=False) as log:
        before = log.last_seq()
        with pytest.raises(LogError, match=r"shuffled.jsonl:\d+: .* refused"):
            import_jsonl(log, path)
        assert log.last_seq() == before
        assert replay(log, strict=True).folded == before


def test_an_export_imported_twice_or_longer_adds_only_what_is_new(tmp_path: Path) -> None:
    _db, lines = exported(tmp_path)
    path = tmp_path / "all.jsonl"
    path.write_text("".join(lines))
    first = import_main(str(tmp_path / "copy.db"), str(path))
    assert first["stored"] == len(lines)
    again = import_main(str(tmp_path / "copy.db"), str(path))
    assert (again["stored"], again["duplicates"]) == (0, len(lines))
    short = tmp_path / "short.jsonl"
    short.write_text("".join(lines[:50]))
    into = str(tmp_path / "grow.db")
    assert import_main(into, str(short))["stored"] == 50
    assert import_main(into, str(path))["stored"] == len(lines) - 50
    with SqlLog.open(into, create=False) as log:
        assert replay(log, strict=True).folded == len(lines)


def test_the_recorder_api_stores_only_what_the_fold_takes() -> None:
    checked = CheckedLog(InMemoryRecorder())
    run = RunEvent(**V, world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0)
    obs = ObsEvent(**V, t=0, s=1, mask=(True, False))
    assert checked.append([run, obs]).stored == 2
    with pytest.raises(Refused, match="not allowed by the mask") as refused:
        checked.append([RewardEvent(**V, t=0, value=1), ActionEvent(**V, t=0, a=1)])
    assert refused.value.index == 1 and checked.last_seq() == 2  # all or nothing
    receipt = checked.append([obs, ActionEvent(**V, t=0, a=0, episode=1)])
    assert (receipt.stored, receipt.duplicates) == (1, 1)
    with pytest.raises(Refused, match="names episode 3"):
        checked.append([ActionEvent(**V, t=0, a=0, episode=3)])


def broken_log(tmp_path: Path) -> tuple[str, int]:
    """A sound log with one row inserted by raw SQL that the fold refuses (the triggers stop
    updates and deletes, not inserts); the seq of that row."""
    db = str(tmp_path / "broken.db")
    with SqlLog.open(db) as log:
        log.append(decided_events(60, episode=30))
        with log.write_tx() as conn:  # a second action for the latest step
            conn.exec_driver_sql(
                "INSERT INTO sct_events (stream, ep, kind, v, t, x, label, dig, at, payload) "
                "SELECT stream, ep, kind, v, t, (x + 1) % 4, label, dig, at, payload "
                "FROM sct_events WHERE kind = 2 ORDER BY seq DESC LIMIT 1"
            )
        return db, log.last_seq()


def test_a_log_broken_by_raw_sql_is_named_skipped_and_still_serves(tmp_path: Path) -> None:
    db, bad = broken_log(tmp_path)
    info = info_main(db, check=True)
    assert [r["seq"] for r in info["refused"]] == [bad]
    assert "does not follow" in info["refused"][0]["why"]
    report = replay_main(db)
    assert report["skipped"]["count"] == 1 and report["skipped"]["first"][0]["seq"] == bad
    with pytest.raises(LogError, match=f"event seq {bad}: action"):
        replay_main(db, strict=True)
    with SqlLog.open(db, create=False) as log:  # what `sct serve` does on start
        svc = SMCService(Session(), log, replay(log).fold)  # type: ignore[arg-type]
        state = svc.state()
        assert state["agents"][0]["steps"] == 60


def test_the_cli_warns_of_skipped_events_and_strict_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensorimotor.cli.main import main

    db, bad = broken_log(tmp_path)
    assert main(["replay", "--db", db, "--json"]) == 0
    captured = capsys.readouterr()
    assert "skipped 1 event(s)" in captured.err and f"seq {bad}" in captured.err
    assert json.loads(captured.out)["skipped"]["count"] == 1
    assert main(["replay", "--db", db, "--strict"]) == 2
    assert main(["log", "info", "--db", db, "--check"]) == 1
    assert f"seq {bad}" in capsys.readouterr().out


def test_verify_exits_non_zero_naming_the_first_differing_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensorimotor.cli.main import main

    events = decided_events(80, episode=40)
    k = next(i for i, e in enumerate(events) if isinstance(e, ActionEvent) and e.t == 5)
    a = events[k]
    assert isinstance(a, ActionEvent)
    events[k] = ActionEvent(**{"run": a.run, "agent": a.agent}, t=5, a=(a.a + 1) % 4, episode=1)
    db = str(tmp_path / "tampered.db")
    with SqlLog.open(db) as log:
        log.append(events)
    for extra in ([], ["--history", "1,2,3,4,5"]):
        assert main(["replay", "--db", db, "--verify", *extra]) == 1
        out = " ".join(capsys.readouterr().out.split())  # rich wraps lines
        assert "first difference: run 'run1' agent 'agent1', episode 1 t=5" in out
        assert "each run's own history lengths" in out


def test_sct_serve_starts_on_a_broken_log_and_strict_refuses(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import threading

    from sensorimotor.services.bus import BusSettings
    from sensorimotor.services.daemon import ServeSettings
    from sensorimotor.services.daemon import main as serve
    from tests.ports import free_endpoint

    db, bad = broken_log(tmp_path)
    bus = BusSettings(listen=(free_endpoint(),))
    stop = threading.Event()
    started: list[SMCService] = []

    def ready(service: SMCService) -> None:
        started.append(service)
        stop.set()

    with caplog.at_level("WARNING", logger="sct.service"):
        assert serve(ServeSettings(db=db, bus=bus), stop, ready) == 0
    assert started and f"skipped 1 event(s) the fold refuses, the first at seq {bad}" in caplog.text
    never = threading.Event()
    timer = threading.Timer(20.0, never.set)  # should it start after all, it stops
    timer.start()
    try:
        with pytest.raises(LogError, match=f"event seq {bad}"):
            serve(ServeSettings(db=db, bus=bus, strict=True), never)
    finally:
        timer.cancel()


@pytest.mark.parametrize(
    ("columns", "why"),
    [
        ("stream, ep, 1, v, t + 1, x, label, 5, at, '{not json'", "payload is not JSON"),
        ("stream, ep, 1, v, t + 1, x, label, 6, at, '[1, 2]'", "payload is not an object"),
        ('stream, ep, 1, v, t + 1, x, label, 7, at, \'{"run": "x"}\'', "payload is not an"),
        ("stream, ep, 1, v, t + 1, x, label, 8, at, '{\"mask\": 3}'", "mask"),
        ("stream, ep, 99, v, t, x, label, dig, at, payload", "unknown kind code 99"),
        ("stream + 40, ep, kind, v, t + 1, x, label, dig, at, payload", "not in the log"),
    ],
)
def test_a_raw_sql_row_that_makes_no_event_is_skipped_like_one_the_fold_refuses(
    tmp_path: Path, columns: str, why: str
) -> None:
    """A row no event can be made of (a payload that is not JSON, an unknown kind or stream)
    is named by `sct log info --check`, skipped by replay and by the service's start, and
    refused with --strict: it never keeps the service from starting."""
    db = str(tmp_path / "rows.db")
    with SqlLog.open(db) as log:
        log.append(decided_events(40, episode=20))
        with log.write_tx() as conn:
            conn.exec_driver_sql(
                "INSERT INTO sct_events (stream, ep, kind, v, t, x, label, dig, at, payload) "
                f"SELECT {columns} FROM sct_events WHERE kind = 1 ORDER BY seq DESC LIMIT 1"
            )
        bad = log.last_seq()
        with pytest.raises(LogError, match=f"event seq {bad}"):
            list(log.read())
    info = info_main(db, check=True)
    assert [r["seq"] for r in info["refused"]] == [bad] and why in info["refused"][0]["why"]
    report = replay_main(db)
    assert report["skipped"]["count"] == 1 and report["skipped"]["first"][0]["seq"] == bad
    with pytest.raises(LogError, match=f"event seq {bad}"):
        replay_main(db, strict=True)
    with SqlLog.open(db, create=False) as log:  # as `sct serve` reads it after its replay
        log.on_broken = lambda seq, why: None
        assert len(list(log.read())) == bad - 1
        svc = SMCService(Session(), log, replay(log).fold)  # type: ignore[arg-type]
        assert svc.state()["agents"][0]["steps"] == 40
