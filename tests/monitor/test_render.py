"""The dashboard rendered from a scripted stream shows the numbers and the paper's words."""

from __future__ import annotations

import io

from rich.console import Console

from sensorimotor.cli.monitor.render import bar, binned, dashboard, most_believed, sparkline
from sensorimotor.cli.monitor.state import MonitorState
from tests.monitor.scripted import pusher_run, state_reply


def screen(state: MonitorState, now: float = 10.0) -> str:
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(dashboard(state, now, height=None))
    return console.export_text()


def lines_with(text: str, word: str) -> list[str]:
    return [line for line in text.splitlines() if word in line]


def scripted_state() -> MonitorState:
    state = MonitorState(source="live client tcp/127.0.0.1:7447")
    state.ingest_liveliness("sct/live/service/svc1", True, 0.0)
    state.ingest_liveliness("sct/live/adapter/pusher", True, 0.0)
    for k, event in enumerate(pusher_run()):
        state.ingest_event(event, 8.0 + k * 0.01)
    state.ingest_state(state_reply(), 9.5)
    return state


def test_agent_panel_shows_steps_labels_feedback_and_streak() -> None:
    text = screen(scripted_state())
    assert "agent pusher" in text and "run r1" in text and "world pusher" in text
    assert "phase learn" in text and "strategy schema" in text
    assert "20 (t=20 of episode 1)" in text
    assert "rewards 7" in text and "penalties 1" in text
    assert "35.0 rewards · 5.0 penalties /100 steps (last 20)" in text  # 7 and 1 of 20 steps
    assert "longest per object: can 5" in text
    # the last step: a hard left that gave an even surface, in the paper's words
    (last,) = [line for line in lines_with(text, "hard left") if " 19 " in line]
    assert "even surface" in last and "explore" in last
    assert lines_with(text, "right arm down") and lines_with(text, "uneven surface")
    penalized = [line for line in lines_with(text, "-1") if " 12 " in line]
    assert penalized and "left arm down" not in penalized[0]  # t=12 is a right arm down
    assert "object in front can" in text


def test_smcs_and_belief_bars() -> None:
    text = screen(scripted_state())
    (h1,) = [line for line in text.splitlines() if "15.375%" in line]  # 123 of 800
    assert "123" in h1 and "45" in h1 and "70" in h1 and "53" in h1
    (h2,) = [line for line in text.splitlines() if "0.356%" in line]  # 456 of 128,000
    assert "456" in h2 and "311" in h2
    smc1 = lines_with(text, "SMC1")
    assert smc1 and "box" in smc1[0] and "0.20" in smc1[0]  # labels sorted: box, then can
    can_rows = [line for line in text.splitlines() if "0.80" in line]
    assert can_rows and "can" in can_rows[0] and "◀" in can_rows[0]  # the object in front
    assert "SMC2" in text and "0.65" in text and "0.35" in text
    assert most_believed({"can": 0.8, "box": 0.2}) == "can"
    assert most_believed({"can": 0.5, "box": 0.5}) is None and most_believed({}) is None


def test_health_panel() -> None:
    text = screen(scripted_state())
    (service,) = lines_with(text, "svc1")
    assert "● svc1" in service and "log 69 events" in service and "rejected 2" in service
    assert "up 1 min 15 s" in service
    assert "● pusher" in lines_with(text, "adapters")[0]
    state = scripted_state()
    state.ingest_liveliness("sct/live/adapter/pusher", False, 10.0)
    later = screen(state, now=15.0)  # the reply is 5.5 s old: the service does not answer
    assert "○ pusher gone 5 s" in later
    assert "no state reply for 5 s" in later


def test_sparkline_of_rewards() -> None:
    text = screen(scripted_state())
    (rewards,) = [line for line in text.splitlines() if line.lstrip("│ ").startswith("rewards ")]
    assert "█" in rewards  # the streak's stretch is fully rewarded
    assert sparkline([0, 0.5, 1.0], top=1.0) == " ▄█"
    assert binned([True, True, False, False], 2) == [1.0, 0.0]
    assert bar(0.5, 8) == "████····" and bar(1.0, 4) == "████" and bar(0.0, 3) == "···"


def test_belief_sparklines_per_history_length() -> None:
    state = scripted_state()
    assert "belief h=" not in screen(state)  # one reply: no line yet
    state.ingest_state(state_reply(), 9.8)
    text = screen(state)
    (h1,) = lines_with(text, "belief h=1")
    (h2,) = lines_with(text, "belief h=2")
    assert "▆▆" in h1 and "▃▃" in h2  # can, in front: 0.8 at h=1, 0.35 at h=2


def test_many_agents_get_a_row_each() -> None:
    state = MonitorState()
    for k in range(5):
        for event in pusher_run(agent=f"bot{k}", run=f"r{k}"):
            state.ingest_event(event, 1.0)
    text = screen(state)
    assert "5 agents" in text
    rows = [line for line in text.splitlines() if "bot" in line]
    assert len(rows) == 5 and all(" 20 " in row and " 7 " in row for row in rows)


def test_no_service_yet() -> None:
    state = MonitorState(source="live")
    state.query_sent(0.0)
    text = screen(state, now=1.0)
    assert "no service seen yet" in text and "no agents yet" in text


def test_a_uniform_belief_is_no_evidence() -> None:
    from sensorimotor.cli.monitor.render import no_evidence

    assert no_evidence({"box": 0.5, "can": 0.5}) and not no_evidence({"box": 0.6, "can": 0.4})
    assert not no_evidence({"cup": 1.0})
