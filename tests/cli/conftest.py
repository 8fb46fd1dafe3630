"""Fixtures: an in-process zenoh session that is always closed."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from sensorimotor.services.bus import BusSettings, open_session


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    """One peer session with no endpoints: it reaches its own subscribers only."""
    with open_session(BusSettings()) as s:
        yield s
