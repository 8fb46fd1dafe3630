"""The dashboard fits every terminal: no line wraps or overflows, the key figures stay."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from sensorimotor.cli.monitor.lines import Part, fit
from sensorimotor.cli.monitor.render import NO_EVIDENCE, dashboard
from sensorimotor.cli.monitor.state import MonitorState
from tests.monitor.scripted import pusher_run, state_reply

SIZES = [(80, 24), (100, 30), (120, 40), (160, 50), (220, 60), (60, 20)]


def state_of(agents: int) -> MonitorState:
    state = MonitorState(source="live client tcp/127.0.0.1:7447")
    state.ingest_liveliness("sct/live/service/svc1", True, 0.0)
    for k in range(agents):
        name = "pusher" if k == 0 else f"pusher{k}"
        state.ingest_liveliness(f"sct/live/adapter/{name}", True, 0.0)
        for j, event in enumerate(pusher_run(agent=name, run=f"r{k + 1}")):
            state.ingest_event(event, 8.0 + j * 0.01)
    reply = state_reply()
    reply["agents"] = [
        {**state_reply(agent="pusher" if k == 0 else f"pusher{k}", run=f"r{k + 1}")["agents"][0]}
        for k in range(agents)
    ]
    state.ingest_state(reply, 9.5)
    return state


def screen(state: MonitorState, width: int, height: int) -> list[str]:
    console = Console(record=True, width=width, height=height, file=io.StringIO())
    console.print(dashboard(state, 10.0))
    return console.export_text().splitlines()


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_one_agent_fits_with_its_key_figures(width: int, height: int) -> None:
    lines = screen(state_of(1), width, height)
    assert len(lines) <= height
    assert all(len(line) <= width for line in lines), max(lines, key=len)
    text = "\n".join(lines)
    for figure in (
        "agent pusher",
        "20 (t=20 of episode 1)",
        "rewards 7",
        "penalties 1",
        "0.80",
        "123",
        "svc1",
        "object in front can",
    ):
        assert figure in text, (figure, width, height)
    if height >= 24:
        assert "rejected 2" in text
        assert "hard left" in text  # the last step's action in the paper's words
    if width >= 120:
        assert "SMCs per history length h" in text and "◀" in text


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_several_agents_fit(width: int, height: int) -> None:
    for agents in (2, 3, 7):
        lines = screen(state_of(agents), width, height)
        assert len(lines) <= height, (agents, width, height)
        assert all(len(line) <= width for line in lines), (agents, max(lines, key=len))
        text = "\n".join(lines)
        assert "agent pusher" in text or "pusher " in text
        assert f"{agents} agents" in text
        assert "20" in text and "7" in text


def test_many_agents_get_rows_and_a_more_line_when_they_do_not_fit() -> None:
    lines = screen(state_of(30), 80, 24)
    assert len(lines) <= 24
    assert any("more agents" in line for line in lines)
    rows = [line for line in lines if line.startswith("pusher")]
    assert rows and all(" 20 " in row for row in rows)


def test_a_wide_screen_shows_more_than_a_small_one() -> None:
    small = "\n".join(screen(state_of(1), 80, 24))
    large = "\n".join(screen(state_of(1), 160, 50))
    assert "belief h=" not in small or "rewards  " in large
    assert "modes" in large and "explore 20" in large
    assert large.count("explore") > small.count("explore")  # more of the last steps


def test_belief_without_evidence_says_so() -> None:
    state = state_of(1)
    reply = state_reply()
    reply["agents"][0]["belief"] = {"1": {"can": 0.5, "box": 0.5}, "2": {"can": 0.9, "box": 0.1}}
    state.ingest_state(reply, 9.9)
    for width, height in SIZES:
        text = "\n".join(screen(state, width, height))
        assert NO_EVIDENCE in text, (width, height)
        assert "0.50" not in text
        assert "0.90" in text


def test_lag_is_said_in_the_header() -> None:
    state = state_of(1)
    state.skip(12_345, 9.0)
    state.frame_s, state.period_s = 0.4, 0.25
    top = screen(state, 160, 50)[0]
    assert "skipped 12,345 old messages" in top and "a frame takes 400 ms" in top
    assert "skipped" not in screen(state, 160, 50)[0].split("slow")[1]
    state.skipped_at = 0.0  # long ago
    assert "skipped" not in "\n".join(screen(state, 160, 50)[:1])


def test_fit_folds_the_highest_rank_first() -> None:
    from rich.text import Text

    parts = [
        Part(0, [Text("a")]),
        Part(2, [Text("t"), Text("1"), Text("2"), Text("3")], 2, 1),
        Part(1, [Text("b")]),
        Part(3, [Text("c")]),
    ]
    assert [t.plain for t in fit(parts, 10)] == ["a", "t", "1", "2", "3", "b", "c"]
    assert [t.plain for t in fit(parts, 5)] == ["a", "t", "2", "3", "b"]
    assert [t.plain for t in fit(parts, 4)] == ["a", "t", "3", "b"]
    assert [t.plain for t in fit(parts, 2)] == ["a", "b"]
    assert [t.plain for t in fit(parts, 1)] == ["a"]
