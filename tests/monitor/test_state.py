"""MonitorState: rates, streaks, labels, merging the bus with state replies."""

from __future__ import annotations

import pytest

from sct_model.events import ActionEvent, EndEvent, ObjectEvent, ObsEvent, RewardEvent
from sensorimotor.cli.monitor.labels import labels_for
from sensorimotor.cli.monitor.state import AgentView, MonitorState, Rate, Streaks
from sensorimotor.services import protocol
from tests.monitor.scripted import pusher_run, state_reply


def test_rate_counts_over_its_window() -> None:
    rate = Rate(window=2.0, bucket=0.5)
    assert rate.per_second(0.0) is None
    for k in range(40):
        rate.add(k * 0.05)  # 20 per second for 2 s
    assert rate.per_second(2.0) == pytest.approx(20, rel=0.15)
    assert rate.per_second(10.0) == 0  # nothing for the last 8 s
    assert rate.total == 40


def test_streaks_are_runs_of_consecutive_rewarded_steps_per_object() -> None:
    s = Streaks()
    for t in (3, 4, 5):
        s.feedback(1, t, 1, "can")
    assert (s.current, s.best) == (3, {"can": 3})
    s.feedback(1, 7, 1, "can")  # step 6 had no reward: a new streak
    assert s.current == 1
    s.feedback(1, 8, 1, "box")  # another object in front: a new streak
    assert s.current == 1 and s.best == {"can": 3, "box": 1}
    s.feedback(1, 9, 1, "box")
    s.feedback(1, 9, -1, "box")  # a penalty ends it
    assert s.current == 0 and s.best["box"] == 2
    s.feedback(1, 10, 1, "box")
    s.feedback(1, 4, 1, "can")  # a late reward for an earlier step changes nothing
    assert s.current == 1
    s.feedback(2, 11, 1, "box")  # a new episode: a new streak
    assert s.current == 1 and s.longest == 3


def test_labels_from_the_world_the_config_or_numbers() -> None:
    pusher = labels_for("pusher", 8, 5)
    assert pusher.action(1) == "hard left" and pusher.sensor(4) == "even surface"
    arena = labels_for("arena", 4, 5)
    assert arena.action(3) == "hard right" and arena.sensor(0) == "background"
    other = labels_for("ev9", 2, 2, {"action_labels": ["push", "pull"]})
    assert other.action(1) == "pull" and other.sensor(1) == "1"
    wrong = labels_for("pusher", 4, 5)  # not the pusher's 8 actions: numbers
    assert wrong.action(1) == "1" and wrong.sensor(4) == "even surface"
    assert labels_for(None, 3, 3).action(2) == "2"


def test_totals_merge_the_reply_with_what_the_bus_showed_since() -> None:
    state = MonitorState()
    events = pusher_run()
    for event in events[:15]:  # run, obs 0 and six steps, the last one rewarded
        state.ingest_event(event, 1.0)
    view = state.agents["pusher"]
    assert view.steps_seen == 6 and view.rewards_seen == 1
    state.ingest_state(state_reply(steps=1000), 2.0)  # the log knows far more
    assert view.steps == 1000 and view.rewards == 7
    for event in events[15:]:
        state.ingest_event(event, 3.0)
    assert view.steps == 1000 + 14 and view.rewards == 7 + 6 and view.penalties == 1 + 1
    assert view.phase == "learn" and view.strategy == "schema"


def test_a_monitor_started_mid_run_adopts_the_reply() -> None:
    state = MonitorState()
    state.ingest_state(state_reply(), 1.0)
    view = state.agents["pusher"]
    assert view.run == "r1" and view.world == "pusher" and view.steps == 20
    assert view.labels.action(1) == "hard left"  # from the world the reply names
    state.ingest_event(ActionEvent(run="r1", agent="pusher", t=20, a=1, mode="reward"), 2.0)
    state.ingest_event(ObsEvent(run="r1", agent="pusher", t=21, s=4, object="box"), 2.0)
    assert state.agents["pusher"] is view and view.steps == 21 and view.object == "box"


def test_rewards_before_the_step_completes_and_rows_are_bounded() -> None:
    view = AgentView(agent="a", run="r")
    view.apply(ObsEvent(run="r", agent="a", t=0, s=0), 0.0)
    view.apply(RewardEvent(run="r", agent="a", t=0, value=1), 0.0)  # before the action
    view.apply(ActionEvent(run="r", agent="a", t=0, a=2), 0.0)
    view.apply(ObsEvent(run="r", agent="a", t=1, s=3), 0.0)
    (row,) = view.recent(5)
    assert (row.a, row.s_next, row.rewarded) == (2, 3, True)
    for t in range(1, 400):
        view.apply(ActionEvent(run="r", agent="a", t=t, a=0), 0.0)
        view.apply(ObsEvent(run="r", agent="a", t=t + 1, s=0), 0.0)
    assert len(view.rows) == 300 and view.recent(1)[0].t == 399


def test_messages_controls_malformed_and_focus() -> None:
    state = MonitorState(agent="pusher")
    for event in pusher_run():
        state.ingest_message(
            protocol.key(event.agent, protocol.KIND_TOPIC[event.kind]),
            protocol.encode_event(event),
            1.0,
        )
    for event in pusher_run(agent="other"):
        state.ingest_message(
            protocol.key("other", protocol.KIND_TOPIC[event.kind]),
            protocol.encode_event(event),
            1.0,
        )
    assert list(state.agents) == ["pusher"] and state.agents["pusher"].steps == 20
    state.ingest_message("sct/pusher/obs", b"\xc1 not msgpack", 1.0)
    obs = ObsEvent(run="r1", agent="pusher", t=21, s=0)
    state.ingest_message("sct/pusher/reward", protocol.encode_event(obs), 1.0)  # wrong topic
    assert state.malformed == 2 and "obs event on topic 'reward'" in (state.last_error or "")
    pause = protocol.Control("pusher", "pause").to_message()
    state.ingest_message("sct/pusher/control", protocol.encode(pause), 1.0)
    assert state.agents["pusher"].paused
    assert state.messages == 2 * len(pusher_run()) + 3


def test_liveliness_and_service_staleness() -> None:
    state = MonitorState(own_id="me")
    state.ingest_liveliness("sct/live/monitor/me", True, 0.0)
    state.ingest_liveliness("sct/live/service/svc1", True, 0.0)
    state.ingest_liveliness("sct/live/adapter/pusher", True, 0.0)
    state.ingest_liveliness("not/a/token", True, 0.0)
    assert sorted(state.peers) == [("adapter", "pusher"), ("service", "svc1")]
    state.ingest_state(state_reply(), 1.0)
    assert state.service_answering("svc1", 2.0) and not state.service_answering("svc1", 9.0)
    state.ingest_liveliness("sct/live/service/svc1", False, 3.0)
    assert not state.peers[("service", "svc1")].alive
    state.ingest_liveliness("sct/live/service/svc1", True, 4.0)  # it came back
    assert state.peers[("service", "svc1")].alive and state.peers[("service", "svc1")].since == 4
    later = state_reply()
    later["stats"]["logged"] = 169
    state.ingest_state(later, 3.0)
    assert state.services["svc1"].logged_per_s == pytest.approx(50.0)


def test_retried_publishes_are_shown_once() -> None:
    state = MonitorState()
    events = pusher_run()
    for k, event in enumerate(events):
        state.ingest_event(event, 1.0)
        if k in (0, 1, 12, 13, 14):  # the run, obs 0, step 5 (rewarded) sent twice
            state.ingest_event(event, 1.0)
    view = state.agents["pusher"]
    assert (view.steps, view.rewards, view.modes) == (20, 7, {"explore": 20})
    assert view.events == len(events) - 1 and view.repeated == 4
    assert view.episode == 1 and view.streaks.best == {"can": 5}
    end = EndEvent(run="r1", agent="pusher")
    placed = ObjectEvent(run="r1", agent="pusher", t=20, label="box")
    for event in (placed, placed, end, end):  # a link re-sends what was not acknowledged
        state.ingest_event(event, 2.0)
    assert view.ended and view.repeated == 6 and view.events == len(events) + 1
