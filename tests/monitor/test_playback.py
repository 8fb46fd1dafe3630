"""Playback like ros2 bag: recorded time at a rate, start offset, seek both ways, loop,
filters by run, agent and kind; arrow keys from a terminal."""

from __future__ import annotations

import os
import pty
from pathlib import Path

import pytest

import sensorimotor.store.log as store_log
from sensorimotor.cli.eventfilter import EventFilter
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.replay import GAP_S, Player
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.store.log import SqlLog
from tests.synthetic import walk_events

T0 = 1_700_000_000_000


def write(db: Path, batches: list[tuple[int, list]], monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Append each batch at its recorded time (ms after T0); the seq after each batch."""
    ends = []
    with SqlLog.open(str(db)) as log:
        for at, events in batches:
            monkeypatch.setattr(store_log, "now_ms", lambda at=at: T0 + at)
            ends.append(log.append(events).last_seq)
    return ends


@pytest.fixture
def timed_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, list[int]]:
    """Three stretches of one walk recorded at 0 s, 2 s and 4 s, and a second agent at 3 s."""
    events = list(walk_events(60, run="w1", agent="walker", seed=2))
    third = len(events) // 3
    other = list(walk_events(10, run="o1", agent="other", seed=3))
    db = tmp_path / "timed.db"
    ends = write(
        db,
        [(0, events[:third]), (2000, events[third : 2 * third]), (3000, other),
         (4000, events[2 * third :])],
        monkeypatch,
    )  # fmt: skip
    return db, ends


def test_plays_at_a_multiple_of_recorded_time(timed_log: tuple[Path, list[int]]) -> None:
    db, ends = timed_log
    with SqlLog.open(str(db), create=False) as log:
        state = MonitorState()
        player = Player(log, state, rate=1.0)
        assert player.span == 4.0
        player.advance(1.0)
        assert state.replay is not None and state.replay.seq == ends[0]
        player.advance(1.0)  # 2 s: the second stretch
        assert state.replay.seq == ends[1] and state.replay.elapsed_s == 2.0
        player.key("+")  # twice as fast: 0.5 s of wall time is 1 s recorded
        player.advance(0.5)
        assert state.replay.seq == ends[2] and set(state.agents) == {"walker", "other"}
        player.advance(0.5)
        assert state.replay.done and state.replay.seq == ends[3]
        assert state.agents["walker"].summary is not None


def test_start_offset_and_seek_forward_and_back(timed_log: tuple[Path, list[int]]) -> None:
    db, ends = timed_log
    with SqlLog.open(str(db), create=False) as log:
        state = MonitorState()
        player = Player(log, state, rate=1.0, start_offset=2.5)
        assert state.replay is not None and state.replay.seq == ends[1]
        steps_then = state.agents["walker"].steps_seen
        player.key("right")  # +10 s: past the end
        assert state.replay.done and state.replay.seq == ends[3]
        player.seek(1.0)  # back: folded again from the start
        assert state.replay.seq == ends[0] and not state.replay.done
        assert "other" not in state.agents  # recorded at 3 s, not yet
        assert state.agents["walker"].steps_seen < steps_then
        summary = state.agents["walker"].summary
        assert summary is not None and summary["steps"] == state.agents["walker"].steps_seen
        player.key("e")
        assert state.replay.done
        player.key("0")
        assert state.replay.seq == ends[0]  # the events at 0 s


def test_loop_starts_again(timed_log: tuple[Path, list[int]]) -> None:
    db, ends = timed_log
    with SqlLog.open(str(db), create=False) as log:
        state = MonitorState()
        player = Player(log, state, rate=100.0, loop=True)
        player.advance(1.0)
        assert state.replay is not None and state.replay.done
        player.advance(0.001)
        assert player.loops == 1 and state.replay.seq == ends[0] and not state.replay.done
        player.key("l")
        assert not state.replay.loop


def test_filters_by_run_agent_and_kind(timed_log: tuple[Path, list[int]]) -> None:
    db, _ = timed_log
    with SqlLog.open(str(db), create=False) as log:
        state = MonitorState()
        Player(log, state, rate=1.0, wanted=EventFilter(agent="other")).advance(10.0)
        assert set(state.agents) == {"other"}
        state = MonitorState()
        only_rewards = EventFilter(run="w1", kinds=frozenset({"run", "reward"}))
        player = Player(log, state, rate=1.0, wanted=only_rewards)
        player.advance(10.0)
        view = state.agents["walker"]
        assert view.steps_seen == 0 and view.rewards_seen > 0  # no obs shown
        assert view.summary is not None and view.summary["steps"] == 60  # the fold saw all
        assert state.replay is not None and state.replay.filters == "run w1, kinds reward,run"


def test_long_pauses_are_shortened(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    events = list(walk_events(10, run="w1", agent="walker", seed=2))
    db = tmp_path / "gap.db"
    write(db, [(0, events[:5]), (3_600_000, events[5:])], monkeypatch)  # an hour apart
    with SqlLog.open(str(db), create=False) as log:
        assert Player(log, MonitorState()).span == GAP_S


def test_arrow_keys_are_read_whole() -> None:
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "r", closefd=False) as stream, KeyReader(stream) as keys:
            assert keys.tty
            os.write(master, b"\x1b[C\x1b[Dx\x1bOA")
            assert [keys.read(1.0) for _ in range(4)] == ["right", "left", "x", "up"]
            os.write(master, b"\x1b")
            assert keys.read(1.0) == "escape"
    finally:
        os.close(master)
        os.close(slave)
