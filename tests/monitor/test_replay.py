"""``sct monitor --log``: a recorded log played into the same screen."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import pytest
from rich.console import Console

import sensorimotor.cli.monitor as monitor_cli
from sct_model.events import ActionEvent, ObsEvent
from sensorimotor.adapters.sim.pusher import PUSHER_ACTIONS, PusherWorld
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.replay import Player, final_state
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from tests.synthetic import walk_events
from tests.waiting import CEILING_S


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sct")
    monitor_cli.register(p.add_subparsers(dest="command"))
    return p


def text_of(state: MonitorState) -> str:
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(dashboard(state, 0.0, keys=""))
    return console.export_text()


@pytest.fixture(scope="module")
def pusher_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log written by the service for a short pusher run (in-process zenoh)."""
    db = tmp_path_factory.mktemp("logs") / "pusher.db"
    with (
        SqlLog.open(str(db)) as log,
        open_session(BusSettings()) as session,
        SMCService(session, log, service_id="rec") as service,
        AgentLink(session, "pusher") as link,
    ):
        world = PusherWorld()
        run_world(world, link, steps=120, seed=5, run="r-rec")
        world.close()
        assert service.wait_idle(CEILING_S)
    return db


@pytest.fixture
def synthetic_log(tmp_path: Path) -> Path:
    db = tmp_path / "walk.db"
    with SqlLog.open(str(db)) as log:
        log.append(list(walk_events(150, run="w1", agent="walker", episode=100, seed=2)))
    return db


def test_final_screen_of_a_pusher_log(pusher_log: Path) -> None:
    with SqlLog.open(str(pusher_log), create=False) as log:
        state = final_state(log)
        events = [s.event for s in log.read()]
        last_seq = log.last_seq()
    view = state.agents["pusher"]
    assert view.steps == 120 and view.ended and view.summary is not None
    assert view.summary["steps"] == 120
    last_action = [e for e in events if isinstance(e, ActionEvent)][-1]
    text = text_of(state)
    assert f"seq {last_seq:,} of {last_seq:,} · end of log" in text
    assert "120 (t=120 of episode 1)" in text
    (row,) = [
        line for line in text.splitlines() if f" {last_action.t} " in line and "explore" in line
    ]
    assert PUSHER_ACTIONS[last_action.a] in row
    assert f"rewards {view.summary['rewards']}" in text
    for label in view.summary["objects"]:
        assert label in text  # a column of the SMC table and a belief bar


def test_sct_monitor_log_once_prints_the_screen_and_saves_svg(
    pusher_log: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "120")
    svg = tmp_path / "screen.svg"
    args = parser().parse_args(["monitor", "--log", str(pusher_log), "--once", "--svg", str(svg)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "end of log" in out and "agent pusher" in out and "SMCs per history length" in out
    image = svg.read_text()
    assert image.startswith("<svg") and "end&#160;of&#160;log" in image  # rich: &#160; spaces


def test_a_synthetic_log_without_labels(synthetic_log: Path) -> None:
    with SqlLog.open(str(synthetic_log), create=False) as log:
        state = final_state(log, agent="walker")
    view = state.agents["walker"]
    assert view.world == "synthetic" and view.labels.action(3) == "3"
    assert view.episode == 2 and view.steps == 150
    assert view.rewards == view.summary["rewards"]  # type: ignore[index]
    assert "world synthetic" in text_of(state)


def test_player_plays_at_its_rate_and_steps(synthetic_log: Path) -> None:
    with SqlLog.open(str(synthetic_log), create=False) as log:
        state = MonitorState()
        player = Player(log, state, rate=1.0)
        # written at once: the events play a millisecond apart, 250 in a quarter second
        assert player.advance(0.25) == 251  # t = 0, 1 ms, ..., 250 ms
        assert state.replay is not None and state.replay.seq == 251
        player.key(" ")  # pause
        assert player.advance(0.25) == 0
        player.key("s")  # one step: up to and including the next observation
        obs = [s for s in log.read(since=251, upto=state.replay.seq)]
        assert isinstance(obs[-1].event, ObsEvent)
        assert all(not isinstance(s.event, ObsEvent) for s in obs[:-1])
        seq = state.replay.seq
        player.key("n")
        assert state.replay.seq == seq + 1
        player.key("+")
        assert player.rate == 2.0 and state.replay.rate == 2.0
        player.key(" ")
        while not state.replay.done:
            player.advance(10.0)
        assert state.replay.seq == log.last_seq()
        assert state.agents["walker"].summary is not None  # folded as it went
        assert player.key("q") is False


def test_usage_errors(tmp_path: Path) -> None:
    p = parser()
    args = p.parse_args(["monitor", "--once"])
    with pytest.raises(UsageError, match="--once plays a recorded log"):
        args.func(args)
    args = p.parse_args(["monitor", "--loop"])
    with pytest.raises(UsageError, match="--loop plays a recorded log"):
        args.func(args)
    args = p.parse_args(["monitor", "--log", "x.db", "--once", "--rate", "2"])
    with pytest.raises(UsageError, match="--rate paces a playback"):
        args.func(args)
    for bad in ("0", "-1", "nan", "inf"):  # refused as the flags are parsed (exit 2)
        with pytest.raises(SystemExit):
            p.parse_args(["monitor", "--log", "x.db", "--rate", bad])
    args = p.parse_args(["monitor", "--log", str(tmp_path / "none.db"), "--once"])
    with pytest.raises(ValueError, match=r"none\.db"):
        args.func(args)
