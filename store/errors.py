"""Errors of the event log that are the user's to fix (a wrong file, a newer log, a bad line)."""

from __future__ import annotations


class LogError(ValueError):
    """A log that cannot be used as given: not a log, corrupt, newer than this sct, or a bad
    import line.  The message says what was found and what to do; nothing was modified."""


class BrokenEvent(LogError):
    """A stored row that makes no event (a payload that is not JSON, an unknown kind or stream,
    fields the event refuses): written around sct, by raw SQL.  Readers that skip events the
    fold refuses skip it too (:attr:`sensorimotor.store.log.SqlLog.on_broken`)."""


class ConnectionReplaced(LogError):
    """The database connection a log was pinned to is gone (the server ended it), and what
    was tied to it (a PostgreSQL session's locks) with it: see :meth:`SqlLog.pin`."""
