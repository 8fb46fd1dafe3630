"""Fixtures: in-process zenoh sessions that are always closed, free loopback ports."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
import zenoh

from sensorimotor.services.bus import BusSettings, open_session


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """One peer session with no endpoints: it reaches its own subscribers only."""
    with open_session(BusSettings()) as s:
        yield s


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"
