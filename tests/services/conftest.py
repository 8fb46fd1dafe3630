"""Fixtures: in-process zenoh sessions that are always closed, free loopback ports."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from sensorimotor.services.bus import BusSettings, open_session
from tests.ports import free_endpoint, free_port

__all__ = ["endpoint", "free_port", "session"]


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """One peer session with no endpoints: it reaches its own subscribers only."""
    with open_session(BusSettings()) as s:
        yield s


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()
