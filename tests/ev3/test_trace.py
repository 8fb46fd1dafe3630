"""Brick traces: record the adapter on the fake brick, replay it without one, spot a change."""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import ev3_dc
import pytest

from sensorimotor.adapters.ev3.fake import FakeBrick, ReplayBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.synthetic import record_synthetic
from sensorimotor.adapters.ev3.trace import (
    Trace,
    TraceError,
    TraceRecorder,
    replay,
    shipped_trace,
)
from sensorimotor.adapters.ev3.transport import (
    BrickCommandError,
    BrickConnectionError,
    open_channel,
)
from tests.ev3.conftest import fast_robot


def test_the_shipped_trace_replays_every_frame_and_step() -> None:
    trace = shipped_trace()  # package data: there in a pip-installed copy too
    assert trace.header["note"].startswith("synthetic") and len(trace.marks) == 31
    report = replay(trace)
    assert report.ok, report.difference
    assert report.steps == 30 and report.frames == len(trace.exchanges) > 100
    kinds = {mark.kind for mark in trace.marks}
    assert kinds == {"reset", "step"}
    actions = {mark.data["action"] for mark in trace.marks if mark.kind == "step"}
    assert len(actions) >= 6  # moves and arm actions both


def test_a_fresh_recording_replays_and_a_changed_trace_is_caught(tmp_path: Path) -> None:
    path = tmp_path / "fresh.jsonl"
    record_synthetic(path, steps=12, seed=3)
    trace = Trace.load(path)
    assert replay(trace).ok
    lines = path.read_text().splitlines()
    # another observation recorded for a step: the replay says which step and what differs
    step_at = next(i for i, line in enumerate(lines) if '"mark":"step"' in line)
    item = json.loads(lines[step_at])
    item["obs"] = (item["obs"] + 1) % 5
    changed = [*lines[:step_at], json.dumps(item), *lines[step_at + 1 :]]
    report = replay(Trace.parse(iter(changed), source="changed"))
    assert not report.ok and report.difference is not None
    assert report.difference.startswith("step 1: obs is ")
    # a frame the adapter would no longer send: the replay names it and stops there
    frame_at = next(i for i, line in enumerate(lines) if '"kind":"frame"' in line)
    item = json.loads(lines[frame_at])
    item["ops"] = "01" + item["ops"]
    changed = [*lines[:frame_at], json.dumps(item), *lines[frame_at + 1 :]]
    report = replay(Trace.parse(iter(changed), source="changed"))
    assert report.difference is not None and "frame 0 differs from the trace" in report.difference


def test_a_replay_brick_serves_the_trace_over_tcp() -> None:
    trace = shipped_trace()
    with ReplayBrick(trace, beacon=False) as brick:
        report = replay(trace, brick.robot_config("tcp"))
        assert report.difference is None, report.difference
        assert brick.replay.left == 0 and not brick.info.errors


def test_the_recorder_keeps_errors_and_lost_connections(tmp_path: Path) -> None:
    path = tmp_path / "raw.jsonl"
    battery = ev3_dc.opUI_Read + ev3_dc.GET_LBATT + ev3_dc.GVX(0)
    with FakeBrick(fast_robot(), beacon=False) as brick:
        config = brick.robot_config("tcp")
        with TraceRecorder(path, config, note="by hand") as recorder:
            channel = recorder.wrap(open_channel(config))
            assert channel.send(battery, 1) == bytes((brick.info.battery_percent,))
            with pytest.raises(BrickCommandError):
                channel.send(b"\x02", 0)  # no such opcode: the brick's error reply
            brick.drop(refuse=True)
            with pytest.raises(BrickConnectionError):
                channel.send(battery, 1)
            channel.close()
    trace = Trace.load(path)
    assert [e.status for e in trace.exchanges] == ["ok", "error", "lost"]
    assert trace.exchanges[0].ops == battery and trace.exchanges[0].global_mem == 1
    assert (
        trace.exchanges[2].error is not None and "lost the connection" in trace.exchanges[2].error
    )
    assert trace.robot == dataclasses.replace(config, source="raw.jsonl [robot]")
    assert trace.header["note"] == "by hand"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "an empty trace"),
        ('{"kind": "frame"}\n', "t.jsonl:1: not an sct EV3 trace"),
        ("nope\n", "t.jsonl:1: not JSON"),
        ('{"kind":"header","format":"sct-ev3-trace","version":9}\n', "trace version 9"),
        (
            '{"kind":"header","format":"sct-ev3-trace","version":1}\n{"kind":"frame","seq":0}\n',
            "t.jsonl:2: a frame line needs 'status'",
        ),
    ],
)
def test_a_broken_trace_file_is_a_one_line_error(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "t.jsonl"
    path.write_text(text)
    with pytest.raises(TraceError, match=message):
        Trace.load(path)


def test_a_trace_with_a_lost_connection_replays_the_reconnect(
    fake: FakeBrick, tmp_path: Path
) -> None:
    """Recorded on the fake, dropped in the middle of a slow move: the replay goes through
    the same loss, reconnect, stop and re-read of the arms, on the recorded clock."""
    path = tmp_path / "lost.jsonl"
    config = fake.robot_config()
    config = dataclasses.replace(config, drive=dataclasses.replace(config.drive, speed=2))
    with TraceRecorder(path, config) as recorder:
        world = EV3PusherWorld(config, trace=recorder)
        with world:
            world.reset(seed=0, options={"object": "can"})
            timer = threading.Timer(0.015, fake.drop)
            timer.start()
            try:
                _, _, info = world.step(3)
            finally:
                timer.cancel()
            assert info["reconnected"] == 1
            world.step(0)
    trace = Trace.load(path)
    assert [e.status for e in trace.exchanges].count("lost") == 1
    report = replay(trace)
    assert report.ok, report.difference
