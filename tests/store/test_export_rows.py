"""The JSON Lines export from stored rows (``RowLines``) writes, byte for byte, what the
export of the events the rows make writes, and raises where a row makes no event."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, Event, ObsEvent
from sensorimotor.store.errors import LogError
from sensorimotor.store.jsonl import write_jsonl, write_pages
from sensorimotor.store.log import SqlLog
from sensorimotor.store.logslice import LogSlice, read_pages, read_slice
from tests.synthetic import walk_events


def mixed(steps: int, agent: str, label_obs: bool) -> list[Event]:
    """A stream with every kind, objects, masks and raw values, and version-1 actions."""
    out: list[Event] = []
    for k, event in enumerate(
        walk_events(steps, agent=agent, episode=7, label_obs=label_obs, seed=3)
    ):  # k, not t: t starts again every episode of 7 steps
        if isinstance(event, ActionEvent) and event.t % 3 == 0:  # stored as version 1
            event = ActionEvent(run=event.run, agent=event.agent, t=event.t, a=event.a)
        elif isinstance(event, ObsEvent) and k % 5 == 4:
            raw = (0.5, None) if k % 2 else None
            mask = (True,) * 8 if not raw else None
            event = ObsEvent(
                run=event.run,
                agent=event.agent,
                t=event.t,
                s=event.s,
                object=event.object,
                raw=raw,
                mask=mask,
            )
        out.append(event)
    return out


def both(log: SqlLog, part: LogSlice | None = None) -> tuple[str, str]:
    by_rows, by_events = io.StringIO(), io.StringIO()
    n = write_pages(read_pages(log, part), by_rows)
    m = write_jsonl(read_slice(log, part), by_events)
    assert n == m
    return by_rows.getvalue(), by_events.getvalue()


@pytest.mark.parametrize("dialect", ["sqlite", "postgresql"])
def test_rows_write_what_events_write(
    dialect: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    url = str(tmp_path / "log.db") if dialect == "sqlite" else request.getfixturevalue("pg_url")
    with SqlLog.open(url) as log:
        log.append(mixed(120, "agent1", label_obs=False))
        log.append(mixed(80, "agent 2".replace(" ", "_"), label_obs=True))
        rows, events = both(log)
        assert rows == events and rows.count("\n") == log.last_seq()
        cut = LogSlice(agent="agent1", kinds=frozenset({"obs", "action"}), first_seq=9)
        rows, events = both(log, cut)
        assert rows == events and rows


@pytest.mark.parametrize(
    "columns",
    [
        "stream, ep, kind, v, -1, x, label, dig, at, payload",  # t < 0
        "stream, ep, kind, v, t, -3, label, dig, at, payload",  # s < 0
        "stream, ep, kind, 9, t + 1, x, label, dig, at, payload",  # a newer version
        "stream + 40, ep, kind, v, t, x, label, dig, at, payload",  # no such stream
    ],
)
def test_a_row_that_makes_no_event_raises_as_the_read_does(tmp_path: Path, columns: str) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(mixed(30, "agent1", label_obs=False))
        with log.write_tx() as conn:
            conn.exec_driver_sql(
                "INSERT INTO sct_events (stream, ep, kind, v, t, x, label, dig, at, payload) "
                f"SELECT {columns} FROM sct_events WHERE kind = 1 ORDER BY seq DESC LIMIT 1"
            )
        bad = log.last_seq()
        with pytest.raises(LogError) as by_events:
            write_jsonl(read_slice(log), io.StringIO())
        with pytest.raises(LogError) as by_rows:
            write_pages(read_pages(log), io.StringIO())
        assert str(by_rows.value) == str(by_events.value) and f"seq {bad}" in str(by_rows.value)


@pytest.mark.parametrize("suffix", [".jsonl", ".mcap"])
def test_an_export_from_a_terminal_shows_its_progress(tmp_path: Path, suffix: str) -> None:
    """The bar follows the pages of rows' seqs; the file gets its mode from the umask; it
    reads back (JSON Lines: a line an event; MCAP: the events and the derived messages)."""
    from mcap.reader import SeekingReader

    from tests.cli.terminal import terminal

    db = tmp_path / "g.db"
    with SqlLog.open(str(db)) as log:
        log.append(mixed(30_000 if suffix == ".jsonl" else 12_000, "agent1", suffix == ".mcap"))
        n = log.last_seq()
    out = tmp_path / f"g{suffix}"
    argv = ["log", "export", "--db", str(db), "--out", str(out)]
    with terminal(argv, str(tmp_path), cols=100) as term:
        code = term.finish(120)
    assert code == 0, term.text
    assert "export" in term.text and "seqs" in term.text
    assert f"exported {n} events" in term.text
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()
    if suffix == ".jsonl":
        assert out.read_text().count("\n") == n
        return
    with out.open("rb") as fh:
        summary = SeekingReader(fh, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count > n


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("derived", [True, False])
def test_mcap_from_rows_is_the_file_from_events(tmp_path: Path, derived: bool) -> None:
    """The same bytes, whole log or a slice, with and without the derived channels."""
    from sensorimotor.store.mcap import write_mcap, write_mcap_pages

    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(mixed(400, "agent1", label_obs=False))
        log.append(mixed(300, "agent2", label_obs=True))
        cut = LogSlice(agent="agent2", kinds=frozenset({"obs", "reward", "object"}), first_seq=50)
        for part in (LogSlice(), cut):
            source = part.streams_only() if derived else part
            by_events, by_rows = io.BytesIO(), io.BytesIO()
            a = write_mcap(read_slice(log, source), by_events, part=part, derived=derived)
            b = write_mcap_pages(read_pages(log, source), by_rows, part=part, derived=derived)
            assert a == b and a.events
            assert by_rows.getvalue() == by_events.getvalue()


def test_observations_with_payloads_past_the_shapes_learnt(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Observations whose masks are new after the most shapes are learnt are
    written as events: the same lines."""
    import sensorimotor.store.eventjson as eventjson

    monkeypatch.setattr(eventjson, "MOST_SHAPES", 3)
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(mixed(200, "agent1", label_obs=True))
        rows, events = both(log)
        assert rows == events and rows.count('"mask"') > 3
