"""Fixtures of the fleet tests: a PostgreSQL schema per test (skipped where none answers),
free loopback ports."""

from __future__ import annotations

from tests.ports import free_port
from tests.store.conftest import pg_unavailable, pg_url

__all__ = ["free_port", "pg_unavailable", "pg_url"]
