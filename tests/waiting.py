"""Waiting in tests: for a signal (a condition that becomes true), never for a fixed time.

Every wait has one generous ceiling, :data:`CEILING_S`: on a busy machine a condition takes
longer to become true, but it does; a ceiling that is reached means something is wrong, and
the message says what did not happen.  (pytest-timeout's per-test limit, set in
pyproject.toml, names a test that hangs anywhere else.)
"""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

CEILING_S = 120.0
"""How long any one wait may take before the test fails: far beyond what any condition needs
on a loaded machine, well within the per-test limit."""


def wait_until(
    condition: Callable[[], object],
    what: str | Callable[[], str],
    ceiling: float = CEILING_S,
    every: float = 0.01,
) -> None:
    """Return once ``condition()`` is true; fail (an ``AssertionError`` naming ``what``)
    when it is still false after ``ceiling`` seconds.  ``what`` may be a callable for a
    message built at failure time (the state reached so far)."""
    deadline = time.monotonic() + ceiling
    while not condition():
        if time.monotonic() > deadline:
            said = what() if callable(what) else what
            raise AssertionError(f"not within {ceiling:.0f} s: {said}")
        time.sleep(every)


def tokens(session: zenoh.Session, key_expr: str) -> list[str]:
    """The keys of the liveliness tokens alive under ``key_expr`` (one query)."""
    replies = session.liveliness().get(key_expr, timeout=1.0)
    return [str(r.ok.key_expr) for r in replies if r.ok is not None]


def wait_for_token(session: zenoh.Session, key_expr: str, what: str) -> None:
    """Wait until a process has declared a liveliness token under ``key_expr`` (it does so
    once it is up: its subscribers declared), e.g. ``sct/live/adapter/**``."""
    wait_until(lambda: tokens(session, key_expr), f"{what} ({key_expr})", every=0.05)
