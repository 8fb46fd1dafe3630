"""``sct monitor --log``: the rate is kept by skipping frames (never by slowing the recorded
time), a far seek folds at once to the same state as playing through, and the playback ends
at the end of the log unless it loops."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

import sensorimotor.store.log as store_log
from sensorimotor.cli.monitor.replay import JUMP_EVENTS, Player
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.store.log import SqlLog
from tests.cli.terminal import terminal
from tests.synthetic import walk_events

T0 = 1_700_000_000_000
STEPS = 4000


@pytest.fixture(scope="module")
def paced_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A walk recorded over 12 s: each batch of 300 events 300 ms after the one before."""
    db = tmp_path_factory.mktemp("pace") / "walk.db"
    events = list(walk_events(STEPS, run="w1", agent="walker", seed=2))
    saved = store_log.now_ms
    try:
        with SqlLog.open(str(db)) as log:
            for k in range(0, len(events), 300):
                store_log.now_ms = lambda k=k: T0 + k  # type: ignore[assignment]
                log.append(events[k : k + 300])
    finally:
        store_log.now_ms = saved  # type: ignore[assignment]
    return db


def summary(state: MonitorState) -> dict[str, object]:
    view = state.agents["walker"]
    assert view.summary is not None
    return dict(view.summary)


def test_a_rate_the_fold_cannot_keep_is_kept_by_skipping_frames(paced_log: Path) -> None:
    with SqlLog.open(str(paced_log), create=False, readonly=True) as log:
        player = Player(log, MonitorState(), rate=1000.0)
        # a frame with almost no time to play: the recorded time keeps the rate anyway
        player.advance(0.005, budget_s=0.0)
        assert player.now == pytest.approx(5.0)
        assert player.jumps == 1 and player.info.elapsed_s == pytest.approx(5.0, abs=0.31)
        due = sum(1 for t in player.times if t <= 5.0)
        assert player.index == due and due > JUMP_EVENTS


def test_a_far_seek_folds_at_once_to_the_state_of_playing_through(paced_log: Path) -> None:
    with SqlLog.open(str(paced_log), create=False, readonly=True) as log:
        through = Player(log, MonitorState(), rate=1.0)
        while through.now < 9.0:
            through.advance(0.5)
        through.summarize(force=True)  # the screen's summaries are about once a second
        seeking = Player(log, MonitorState(), rate=1.0, start_offset=11.0)
        started = time.monotonic()
        seeking.seek(through.now)  # back: more than JUMP_EVENTS events from the start
        took = time.monotonic() - started
        assert seeking.jumps >= 1 and seeking.info.seq == through.info.seq
        assert summary(seeking.state) == summary(through.state)
        assert took < 5.0  # a ceiling for a busy machine; about 0.1 s on a quiet one


def test_the_playback_ends_at_the_end_unless_it_loops(paced_log: Path) -> None:
    with SqlLog.open(str(paced_log), create=False, readonly=True) as log:
        player = Player(log, MonitorState(), rate=100.0)
        player.advance(1.0)
        assert player.info.done and not player.finished
        player.advance(0.1)
        assert player.finished
        looping = Player(log, MonitorState(), rate=100.0, loop=True)
        looping.advance(1.0)
        looping.advance(0.1)
        assert not looping.finished and looping.loops == 1


def test_on_a_terminal_it_exits_at_the_end_and_prints_the_final_screen(
    paced_log: Path, tmp_path: Path
) -> None:
    argv = ["monitor", "--log", str(paced_log), "--rate", "20"]
    with terminal(argv, str(tmp_path), cols=100, rows=30) as term:
        code = term.finish(60)  # 12 recorded seconds at 20x, no key pressed
    assert code == 0, term.text[-2000:]
    assert "end of log" in term.text and "Traceback" not in term.text
