"""A lost connection: motors stopped (or left to end their bounded move), and a clear error."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest

from sensorimotor.adapters.ev3.config import RobotConfig
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.transport import BrickConnectionError, _Deadline
from tests.waiting import wait_until


def slow_drive(config: RobotConfig, **brick: object) -> RobotConfig:
    """Hard moves of 5 brick seconds (0.12 s here), so a drop lands in the middle of one."""
    config = replace(config, drive=replace(config.drive, speed=2, timeout_s=5.0))
    return config.with_brick(**brick) if brick else config


def drop_soon(fake: FakeBrick, *, refuse: bool) -> threading.Timer:
    timer = threading.Timer(0.015, fake.drop, kwargs={"refuse": refuse})
    timer.start()
    return timer


def test_a_lost_connection_is_restored_and_every_motor_stopped_first(fake: FakeBrick) -> None:
    with EV3PusherWorld(slow_drive(fake.robot_config())) as world:
        world.reset(seed=0)
        timer = drop_soon(fake, refuse=False)
        try:
            obs, feedback, info = world.step(3)
        finally:
            timer.cancel()
        assert info["reconnected"] == 1 and info["interrupted"] and feedback == 0
        assert 0 <= obs < 5 and world.reconnects == 1 and fake.connections == 2
        with fake.state() as body:
            assert not body.running()
            drive = body.motors["B"]
            assert drive.history[-1][1] == "stop"  # stopped after the reconnect...
            assert 0 < drive.tacho < 95  # ...before the move would have ended (102 degrees)
        assert world.step(2)[2]["reconnected"] == 0  # and the robot goes on


def test_a_connection_that_cannot_be_restored_raises_a_clear_error(fake: FakeBrick) -> None:
    world = EV3PusherWorld(slow_drive(fake.robot_config()))
    world.reset(seed=0)
    timer = drop_soon(fake, refuse=True)
    try:
        with pytest.raises(BrickConnectionError) as caught:
            world.step(3)
    finally:
        timer.cancel()
    message = str(caught.value)
    assert "lost the connection to the TCP brick" in message and "'hard right'" in message
    assert "2 reconnect tries failed" in message and "bounded step move" in message
    assert fake.rejected == 2
    with fake.state() as body:
        assert body.running() == {"B", "C"}  # nobody could stop them...

    def stopped() -> bool:
        with fake.state() as body:
            return not body.running()

    wait_until(stopped, "the bounded move ended by itself, braked")
    with fake.state() as body:
        assert not body.running()
        assert body.motors["B"].history[-1][1] == "done"
    with pytest.raises(RuntimeError):
        world.step(0)
    world.close()
    world.close()


def test_a_brick_that_stops_answering_counts_as_lost(fake: FakeBrick) -> None:
    config = fake.robot_config().with_brick(timeout_s=0.1, reconnect_tries=0)
    with EV3PusherWorld(config) as world:
        world.reset(seed=0)
        fake.latency_s = 0.3
        with pytest.raises(BrickConnectionError, match="timed out"):
            world.step(0)
        fake.latency_s = 0.0


def test_the_usb_deadline_gives_up_on_a_call_that_hangs() -> None:
    """USB replies are read by ev3-dc without a timeout: each frame goes through a worker
    thread that the caller waits for at most timeout_s."""
    release = threading.Event()
    deadline = _Deadline(0.2)
    try:
        assert deadline.call(lambda: 42) == 42
        with pytest.raises(ZeroDivisionError):
            deadline.call(lambda: 1 // 0)
        started = time.monotonic()
        with pytest.raises(TimeoutError, match=r"no reply within 0\.2 s"):
            deadline.call(release.wait)
        assert time.monotonic() - started < 1.0
    finally:
        release.set()
        deadline.close()
