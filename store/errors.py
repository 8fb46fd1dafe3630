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


class ConcurrencyConflict(LogError):
    """An append named the stream positions its writer expects (the seq of the last event of
    each stream it has folded), and the log holds other ones: another writer appended to
    those streams meanwhile.  Nothing of the append was stored.  ``conflicts`` maps each such
    stream (run, agent) to (expected, actual); ``last_seq`` is the log's last seq at the
    check, so that the writer can read what it has not seen (``read(since=...)``)."""

    def __init__(self, conflicts: dict[tuple[str, str], tuple[int, int]], last_seq: int) -> None:
        shown = "; ".join(
            f"run {run!r}, agent {agent!r}: the writer expected "
            + (f"seq {want}" if want else "no event")
            + ", the log has "
            + (f"seq {got}" if got else "no event")
            for (run, agent), (want, got) in sorted(conflicts.items())[:3]
        )
        more = f" (and {len(conflicts) - 3} more streams)" if len(conflicts) > 3 else ""
        super().__init__(
            f"another writer appended to the stream(s) this append continues ({shown}{more}); "
            "nothing was stored: read what the log holds now and try again"
        )
        self.conflicts = conflicts
        self.last_seq = last_seq
