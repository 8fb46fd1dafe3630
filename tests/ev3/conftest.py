"""Fixtures: a fast robot file, a fake brick on 127.0.0.1 and an EV3 world connected to it."""

from __future__ import annotations

import fcntl
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from sensorimotor.adapters.ev3.config import RobotConfig, robot_from_dict
from sensorimotor.adapters.ev3.fake import BEACON_PORT, FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.services.bus import BusSettings, open_session
from tests.waiting import wait_until

TIME_SCALE = 40.0
"""The fake brick runs 40 times faster than a robot: 25 samples per brick second = 1000/s."""


def fast_robot(**tables: dict[str, Any]) -> RobotConfig:
    """The default robot, sampled and timed for a fake brick running ``TIME_SCALE`` x."""
    data: dict[str, dict[str, Any]] = {
        "brick": {"timeout_s": 2.0, "reconnect_tries": 2, "reconnect_delay_s": 0.0},
        "sensor": {"sample_hz": 25.0 * TIME_SCALE},
        "drive": {"timeout_s": 3.0},  # a ceiling: a move takes about 0.1 s here, if not busy
        "arms": {"timeout_s": 3.0},
        "fake": {"time_scale": TIME_SCALE, "seed": 3},
    }
    for name, table in tables.items():
        data.setdefault(name, {}).update(table)
    return robot_from_dict(data, source="fast robot")


@pytest.fixture
def fake() -> Iterator[FakeBrick]:
    with FakeBrick(fast_robot(), beacon=False) as brick:
        yield brick


def connect_world(brick: FakeBrick, transport: str = "tcp") -> EV3PusherWorld:
    """An EV3 world on ``brick``, told by the fake's experimenter what it puts down."""
    world = EV3PusherWorld(brick.robot_config(transport))
    with brick.state() as body:
        body.on_place = world.place
        world.place(body.object_label)
    return world


@pytest.fixture
def world(fake: FakeBrick) -> Iterator[EV3PusherWorld]:
    w = connect_world(fake)
    try:
        yield w
    finally:
        w.close()


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """One peer session with no endpoints: it reaches its own subscribers only."""
    with open_session(BusSettings()) as s:
        yield s


LOCK = Path(tempfile.gettempdir()) / "sct-ev3-wifi-3015.lock"


@pytest.fixture(scope="module")
def wifi_brick() -> Iterator[FakeBrick]:
    """A fake brick that sends the UDP beacon, for ev3-dc's own WiFi connect (one module at a
    time per machine: the client binds UDP 3015)."""
    with LOCK.open("w") as lock:

        def locked() -> bool:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            return True

        wait_until(locked, f"the lock {LOCK} (another WiFi handshake test holds it)", every=0.1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("", BEACON_PORT))
            except OSError as exc:
                pytest.skip(f"UDP port {BEACON_PORT} is taken ({exc}): ev3-dc cannot bind it")
        with FakeBrick(fast_robot()) as brick:
            yield brick
